"""The closed loop in simulated time, run and measured as a user would: for tests and benches.

:func:`run_closed_loop` starts the recorder, the dynamics node (``config/bd_ros.yaml`` without
thermal noise, owning ``/clock`` at a real-time factor) and the heading controller (``use_sim_time``) as separate
processes, sends one course goal, lets it settle (at least a given simulated time, and until
the controller's status says ``settled``), measures for a while and stops them. What it returns
(:class:`LoopRun`) is measured outside the nodes:

* the achieved real-time factor: ``/clock`` values against the wall-clock times a probe in this
  process received them (a least-squares slope over the measurement window);
* the CPU of each process over the window (psutil);
* from the recorder's log, read with the ``mcap`` library and ``mcap-ros2-support``'s decoder
  (not the package's own reader): the course travelled (direction of the displacement over
  :data:`COURSE_WINDOW_S` of simulated time), the controller's updates per simulated second (its
  status messages), and the poses recorded against the node's own count of poses published
  (``published_ticks`` of its ``/diagnostics``) between two of its diagnostics.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from ros_helpers import Proc, RosClient, cpu_seconds, python_module, ros_env, wait_for
from shipped import NOISE_FREE_CONFIG

# The shipped configuration without thermal noise: the loop's timing and replay are compared
# with the core exactly (the controller under noise: test_controller_noise.py).
CONFIG = NOISE_FREE_CONFIG
#: Simulated seconds over which the direction of travel is measured (the default robot turns
#: with a time constant of about 23 s; its heading wobbles much faster than that only in the
#: full model).
COURSE_WINDOW_S = 40.0
STATUS_TOPIC = '/heading_controller_node/status'


@dataclass
class LoopRun:
    """What one closed-loop run measured (see the module docstring)."""

    factor: float                       # real_time_factor asked
    achieved_factor: float              # /clock against the wall clock
    sim_window_s: tuple[float, float]   # simulated times of the measurement window
    settle_s: float                     # simulated s from the goal to settled (NaN: never)
    wall_window_s: float
    course_errors_rad: list[float]      # one per pose in the window with a full course window
    control_updates_per_sim_s: float    # status messages per simulated second in the window
    reported_control_rate_hz: float     # the controller's achieved_control_rate_hz (last)
    stamp_interval_s: float             # mean simulated time between recorded poses
    published: int                      # the node's count between two of its diagnostics
    recorded: int                       # poses in the log between the same two stamps
    cpu_percent: dict[str, float]       # % of one core per process over the window
    load_average: tuple[float, float, float]
    diagnostics: dict = field(default_factory=dict)   # the dynamics node's last (from the log)
    log_path: Path | None = None
    outputs: dict[str, str] = field(default_factory=dict)   # stderr of each node

    @property
    def max_course_error_rad(self) -> float:
        return max((abs(e) for e in self.course_errors_rad), default=math.nan)


def _ros_params(params: dict) -> list[str]:
    out = []
    for k, v in params.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        out += ['-p', f'{k}:={v!r}' if isinstance(v, float) else f'{k}:={v}']
    return out


class _Probe(RosClient):
    """This process's node (:class:`ros_helpers.RosClient`): /clock receipt times, the
    controller's status, the course goal."""

    def __init__(self, domain_id: int):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, String

        super().__init__(domain_id, 'closed_loop_probe')
        self.clock: list[tuple[float, float]] = []      # (wall s, simulated s)
        self.status: dict | None = None
        self.wanted: float | None = None        # the course goal sent
        self.taken_at: float | None = None      # status stamp (s) first showing it
        self.settled_at: float | None = None    # ... and first settled (see _on_status)
        with self.lock:
            self.node.create_subscription(
                Clock, '/clock', self._on_clock,
                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            self.node.create_subscription(String, STATUS_TOPIC, self._on_status, 10)
        self.goal_pub = self.publisher('course_goal', Float64)
        self._float = Float64

    def _on_clock(self, msg):
        self.clock.append((time.monotonic(), msg.clock.sec + msg.clock.nanosec * 1e-9))

    def _on_status(self, msg):
        with contextlib.suppress(ValueError):
            status = self.status = json.loads(msg.data)
            goal = status.get('goal') or {}
            if (self.wanted is None or goal.get('kind') != 'course'
                    or abs(goal.get('rad', 1e9) - self.wanted) > 1e-9):
                return
            if self.taken_at is None:
                self.taken_at = status.get('stamp_s')
            # Settled: the course it measures and the heading it steers to, both within 1 deg
            # (the course alone can pass through the goal while the robot still turns).
            if (self.settled_at is None and status.get('settled')
                    and abs(status.get('heading_error_rad') or 1.0) < math.radians(1.0)):
                self.settled_at = status.get('stamp_s')

    @property
    def sim_now(self) -> float:
        return self.clock[-1][1] if self.clock else 0.0

    def send_course_goal(self, course_rad: float, timeout: float) -> None:
        """Publish the goal until the controller's status shows it."""
        self.wanted, self.taken_at, self.settled_at = course_rad, None, None

        def taken():
            if self.taken_at is not None:
                return True
            self.goal_pub.publish(self._float(data=course_rad))
            return False
        wait_for(taken, timeout, interval=0.2, what='the controller to take the course goal')


def _slope(samples: list[tuple[float, float]]) -> float:
    """Least-squares slope of simulated against wall time."""
    n = len(samples)
    if n < 2:
        return math.nan
    mw = sum(w for w, _ in samples) / n
    ms = sum(s for _, s in samples) / n
    num = sum((w - mw) * (s - ms) for w, s in samples)
    den = sum((w - mw) ** 2 for w, _ in samples)
    return num / den if den > 0 else math.nan


def read_log(log_path: Path) -> dict[str, list]:
    """Poses ``(stamp s, x, y)``, controller statuses (dicts) and the dynamics node's
    diagnostics (``(stamp s, key/values)``) of a bag directory or .mcap file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(log_path)
    files = sorted(path.glob('*.mcap')) if path.is_dir() else [path]
    out: dict[str, list] = {'pose': [], 'status': [], 'diagnostics': [], 'clock': []}
    for f in files:
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, channel, message, msg in reader.iter_decoded_messages(
                    topics=['/pose', STATUS_TOPIC, '/diagnostics', '/clock']):
                if channel.topic == '/pose':
                    st = msg.header.stamp
                    out['pose'].append((st.sec + st.nanosec * 1e-9, msg.pose.position.x,
                                        msg.pose.position.y))
                elif channel.topic == STATUS_TOPIC:
                    out['status'].append(json.loads(msg.data))
                elif channel.topic == '/clock':
                    out['clock'].append(msg.clock.sec + msg.clock.nanosec * 1e-9)
                else:
                    for s in msg.status:
                        if s.name.endswith(': dynamics'):
                            st = msg.header.stamp
                            out['diagnostics'].append(
                                (st.sec + st.nanosec * 1e-9, {k.key: k.value for k in s.values}))
    for key in ('pose', 'diagnostics'):
        out[key].sort(key=lambda r: r[0])
    return out


def course_errors(poses: list[tuple[float, float, float]], goal_rad: float,
                  t_start: float, t_end: float, window_s: float = COURSE_WINDOW_S
                  ) -> list[float]:
    """Course (direction of the displacement over the preceding ``window_s``, or over three
    stamp intervals if those are longer) minus ``goal_rad``, wrapped, at each pose stamped in
    ``[t_start, t_end]``."""
    inside = [p for p in poses if t_start - 4 * window_s <= p[0] <= t_end]
    if len(inside) < 2:
        return []
    gaps = sorted(b[0] - a[0] for a, b in zip(inside, inside[1:]))
    window = max(window_s, 3 * gaps[len(gaps) // 2])
    errors = []
    j = 0
    for t, x, y in inside:
        if t < t_start:
            continue
        while inside[j + 1][0] <= t - window:
            j += 1
        t0, x0, y0 = inside[j]
        if t - t0 < 0.9 * window or (x, y) == (x0, y0):
            continue
        c = math.atan2(y - y0, x - x0)
        errors.append(math.remainder(c - goal_rad, 2 * math.pi))
    return errors


def count_loss(log: dict[str, list], t_start: float, t_end: float) -> tuple[int, int]:
    """``(published, recorded)``: the node's ``published_ticks`` between its first diagnostics
    stamped at or after ``t_start`` and its last at or before ``t_end``, and the poses in the
    log stamped in between (the first excluded, the last included)."""
    diags = [(t, int(kv['published_ticks'])) for t, kv in log['diagnostics']
             if t_start <= t <= t_end and 'published_ticks' in kv]
    if len(diags) < 2:
        return 0, 0
    (ta, na), (tb, nb) = diags[0], diags[-1]
    recorded = sum(1 for t, _, _ in log['pose'] if ta < t <= tb)
    return nb - na, recorded


def run_closed_loop(domain_id: int, out_dir: Path, factor: float, *,
                    course_goal_rad: float = math.radians(60.0), settle_sim_s: float = 200.0,
                    measure_wall_s: float = 5.0, measure_sim_s: float = 100.0,
                    dynamics_params: dict | None = None, controller_params: dict | None = None,
                    start_timeout_s: float = 30.0, settle_wall_s: float = 60.0) -> LoopRun:
    """Run the closed loop at ``factor`` and measure it (see the module docstring).

    The goal is sent once the nodes are up; the measurement window starts when the controller
    has said ``settled`` and at least ``settle_sim_s`` simulated seconds have passed (or when
    ``settle_wall_s`` wall seconds have passed, settled or not) and lasts at least
    ``measure_wall_s`` wall seconds and ``measure_sim_s`` simulated seconds.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / 'log'
    env = ros_env(domain_id)
    dyn = dict(publish_clock=True, real_time_factor=float(factor), **(dynamics_params or {}))
    ctrl = dict(use_sim_time=True, **(controller_params or {}))
    cmds = {
        'recorder_node': python_module('bd_ros.nodes.recorder_node', '--ros-args', '-p',
                                       f'output:={log_path}', '-p', 'use_sim_time:=true'),
        'dynamics_node': python_module('bd_ros.nodes.dynamics_node', '--ros-args',
                                       '--params-file', str(CONFIG), *_ros_params(dyn)),
        'heading_controller_node': python_module(
            'bd_ros.nodes.heading_controller_node', '--ros-args', '--params-file', str(CONFIG),
            *_ros_params(ctrl)),
    }
    procs: dict[str, Proc] = {}
    probe = None
    outputs: dict[str, str] = {}
    try:
        for name, cmd in cmds.items():
            procs[name] = Proc(cmd, env=env)
        probe = _Probe(domain_id)

        def up():
            for name, p in procs.items():
                if p.popen.poll() is not None:
                    raise AssertionError(f'{name} exited\n{p.describe()}')
            return probe.clock and probe.goal_pub.get_subscription_count() > 0
        wait_for(up, start_timeout_s, what='the nodes to start')
        probe.send_course_goal(course_goal_rad, start_timeout_s)
        t_goal = probe.taken_at
        wall_limit = 60.0 + 5 * (settle_sim_s + measure_sim_s) / factor
        wait_for(lambda: probe.sim_now >= t_goal + settle_sim_s, wall_limit,
                 what=f'{settle_sim_s:g} simulated seconds')
        settle_deadline = time.monotonic() + settle_wall_s
        wait_for(lambda: probe.settled_at is not None or time.monotonic() > settle_deadline,
                 settle_wall_s + 5, what='the controller to settle')
        settle_s = math.nan if probe.settled_at is None else probe.settled_at - t_goal
        pids = {name: p.popen.pid for name, p in procs.items()}
        cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()}
        wall_a, sim_a = time.monotonic(), probe.sim_now
        wait_for(lambda: time.monotonic() - wall_a >= measure_wall_s
                 and probe.sim_now - sim_a >= measure_sim_s, wall_limit + measure_wall_s,
                 interval=0.05, what='the measurement window')
        wall_b, sim_b = time.monotonic(), probe.sim_now
        cpu = {name: 100.0 * (cpu_seconds(pid) - cpu0[name]) / (wall_b - wall_a)
               for name, pid in pids.items()}
        load = os.getloadavg()
        achieved = _slope([s for s in probe.clock if wall_a <= s[0] <= wall_b])
        reported = (probe.status or {}).get('achieved_control_rate_hz')
    finally:
        if probe is not None:
            probe.close()
        for name in ('dynamics_node', 'heading_controller_node', 'recorder_node'):
            p = procs.get(name)
            if p is None:
                continue
            p.send_signal(signal.SIGINT)
            with contextlib.suppress(AssertionError):
                p.wait(20)
            outputs[name] = p.stderr
            p.__exit__(None, None, None)
    log = read_log(log_path)
    statuses = [s for s in log['status'] if sim_a <= s.get('stamp_s', -1) <= sim_b]
    stamps = [t for t, _, _ in log['pose'] if sim_a <= t <= sim_b]
    published, recorded = count_loss(log, sim_a, sim_b)
    return LoopRun(
        factor=factor, achieved_factor=achieved, sim_window_s=(sim_a, sim_b), settle_s=settle_s,
        wall_window_s=wall_b - wall_a,
        course_errors_rad=course_errors(log['pose'], course_goal_rad, sim_a, sim_b),
        control_updates_per_sim_s=len(statuses) / (sim_b - sim_a),
        reported_control_rate_hz=math.nan if reported is None else float(reported),
        stamp_interval_s=((stamps[-1] - stamps[0]) / (len(stamps) - 1) if len(stamps) > 1
                          else math.nan),
        published=published, recorded=recorded, cpu_percent=cpu, load_average=load,
        diagnostics=log['diagnostics'][-1][1] if log['diagnostics'] else {},
        log_path=log_path, outputs=outputs)
