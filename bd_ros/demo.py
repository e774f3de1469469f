"""bd-demo: the whole product, end to end, in under a minute of wall time.

Starts the dynamics node, the heading controller and the recorder as separate processes (as
``ros2 run`` would) with the shipped configuration, in simulated time owned by the dynamics node
(``publish_clock``) at a high real-time factor (it prints the factor achieved), and runs a
scenario: straight travel on three courses that need different
forcings (one a reversal), then a goal point. It measures every goal itself from the published
pose (not from what the controller says), prints a table, writes the log and the report's plots,
and exits non-zero if any goal was missed.

The parts: :class:`NodeProcesses` starts and stops the nodes; :class:`DemoClient` is the demo's
own node (goals out; poses, forcing and status in); :func:`drive_course`,
:func:`drive_to_goal_point` and :func:`write_report` are the scenario's steps, which :func:`run`
calls in order.
"""
from __future__ import annotations

import datetime
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory

from bd_ros.common import ArgumentParser
from bd_ros.config import load_params_file, robot_from_values
from bd_ros.conversions import (InputError, forcing_schedule_from_msg, pose_stamped_from_msg,
                                pose_stamped_to_msg, stamp_from_msg)
from bd_ros.core.model.angles import angle_difference
from bd_ros.core.world.simulator import Simulator

#: Courses of the scenario, degrees: the second reverses the first; the third needs yet
#: another forcing.
COURSES_DEG = (60.0, 240.0, 150.0)
#: A course goal is reached when the measured course is this close to it (degrees).
COURSE_TOLERANCE_DEG = 1.0
#: Simulated seconds given to each course goal, and the window over which the travel direction
#: is measured: 100 s, long against the robot's turning (time constants of a few to ~25 s) and
#: against its thermal diffusion at room temperature (about 1 um in 100 s, across some 65 um
#: of travel).
COURSE_TIME_S = 750.0
WINDOW_S = 100.0
#: The goal point: this far from the robot, at this angle (CCW) from its course at the time.
GOAL_DISTANCE_M = 100e-6
GOAL_BEARING_FROM_COURSE_RAD = 0.6
#: Simulated seconds the robot has to reach the goal point and stop there.
GOAL_TIMEOUT_S = 1500.0
#: Simulated seconds per wall second: the scenario (some 2500 simulated seconds) in under
#: half a minute of wall time.
DEFAULT_REAL_TIME_FACTOR = 100.0
#: The nodes, in the order they start (the recorder first, so that it sees every topic from
#: the start); they stop in the reverse order.
NODE_NAMES = ('recorder_node', 'dynamics_node', 'heading_controller_node')

#: One pose sample: (simulated time s, x m, y m).
Sample = tuple[float, float, float]


def find_config(name: str = 'bd_ros.yaml') -> Path:
    """The installed ``share/bd_ros/config`` file, else the source tree's."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        p = Path(get_package_share_directory('bd_ros')) / 'config' / name
        if p.is_file():
            return p
    except (PackageNotFoundError, OSError):  # no ament index (a pip install, no AMENT_PREFIX_PATH)
        pass
    p = Path(__file__).resolve().parent.parent / 'config' / name
    if not p.is_file():
        raise FileNotFoundError(f'cannot find config/{name}')
    return p


@dataclass
class GoalResult:
    """One row of the demo's table."""

    kind: str
    wanted: str
    reached: str
    ok: bool
    predicted_speed_um_s: float = math.nan
    measured_speed_um_s: float = math.nan
    settle_s: float = math.nan


# --------------------------------------------------------------------------- the node processes

class NodeProcesses:
    """The demo's nodes as child processes, started and stopped as a context manager.

    Entering starts each command of ``commands`` (name -> argv) in their order, each in its own
    session with stdout and stderr in ``<out_dir>/<name>.out``. Leaving stops them in the
    reverse order (SIGINT, then SIGKILL after ``stop_timeout_s``), closes every output file and
    fills :attr:`exit_codes`.

    Attributes
    ----------
    exit_codes : dict
        Exit status of each node started, once the context has been left (``-N``: signal N).
    """

    def __init__(self, commands: Mapping[str, Sequence[str]], out_dir: Path,
                 env: Mapping[str, str], stop_timeout_s: float = 10.0):
        self._commands = {name: list(cmd) for name, cmd in commands.items()}
        self._out_dir = Path(out_dir)
        self._env = dict(env)
        self._stop_timeout_s = stop_timeout_s
        self._procs: dict[str, subprocess.Popen] = {}
        self._files = []
        self.exit_codes: dict[str, int] = {}

    def output_path(self, name: str) -> Path:
        """Where node ``name`` writes its output."""
        return self._out_dir / f'{name}.out'

    def __enter__(self) -> NodeProcesses:
        try:
            for name, cmd in self._commands.items():
                f = open(self.output_path(name), 'w')
                self._files.append(f)
                self._procs[name] = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT,
                                                     env=self._env, start_new_session=True)
        except BaseException:
            self._stop_all()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._stop_all()

    def check(self) -> None:
        """Raise ``RuntimeError`` naming the first node that has exited (and its output file)."""
        for name, p in self._procs.items():
            if p.poll() is not None:
                raise RuntimeError(f'{name} exited with status {p.returncode}; see '
                                   f'{self.output_path(name)}')

    def _stop_all(self) -> None:
        try:
            for name in reversed(list(self._procs)):
                self.exit_codes[name] = self._stop(self._procs[name])
        finally:
            for f in self._files:
                f.close()
            self._files.clear()

    def _stop(self, proc: subprocess.Popen) -> int:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(self._stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode


# --------------------------------------------------------------------------- the demo's node

class ClientNode:
    """A node of the demo's own in its own rclpy context, spun by a single-threaded executor.

    A context manager: entering creates the context and the node (:meth:`_create_node`, with
    its endpoints); leaving destroys both.
    """

    _context = _node = _executor = None

    def _create_node(self, context) -> Node:
        raise NotImplementedError

    def __enter__(self):
        self._context = rclpy.Context()
        self._context.init()
        try:
            self._node = self._create_node(self._context)
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._executor is not None:
            self._executor.shutdown()
        if self._node is not None:
            self._node.destroy_node()
        self._context.try_shutdown()


class DemoClient(ClientNode):
    """The demo's own node: sends goals to the heading controller, reads what the nodes publish.

    A context manager: entering creates an rclpy context and the node ``bd_demo``; leaving
    destroys both. It subscribes to ``pose`` (kept as :attr:`samples`), ``forcing_schedule``
    (the latest command) and ``heading_controller_node/status`` (the latest status), and publishes
    ``course_goal`` and ``goal_pose``.

    Parameters
    ----------
    check : callable, optional
        Called while waiting; raises to stop the wait (e.g. :meth:`NodeProcesses.check` when a
        node has died).
    """

    #: Wall seconds between two sends of a goal the controller has not shown yet, and sends
    #: before giving up.
    RESEND_PERIOD_S = 0.5
    MAX_SENDS = 40

    def __init__(self, check: Callable[[], None] = lambda: None):
        self._check = check
        self.samples: list[Sample] = []
        self.forcing: tuple[float, float, float] | None = None
        self.status: dict | None = None
        self._first_wall = self._last_wall = None      # (wall s, simulated s) of a pose

    def _create_node(self, context) -> Node:
        # Wall-clock time: everything the demo measures is stamped by the nodes, and a node
        # on simulated time would also take every /clock step (one per dynamics tick).
        node = Node('bd_demo', context=context)
        node.create_subscription(PoseStamped, 'pose', self._on_pose, 50)
        node.create_subscription(JointTrajectory, 'forcing_schedule', self._on_schedule, 10)
        node.create_subscription(String, 'heading_controller_node/status', self._on_status, 10)
        self._course_pub = node.create_publisher(Float64, 'course_goal', 10)
        self._goal_pub = node.create_publisher(PoseStamped, 'goal_pose', 10)
        return node

    # ---- what the nodes publish
    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            x, y, _ = pose_stamped_from_msg(msg)
        except InputError:
            return
        t = stamp_from_msg(msg.header.stamp) * 1e-9
        self.samples.append((t, x, y))
        self._last_wall = (time.monotonic(), t)
        if self._first_wall is None:
            self._first_wall = self._last_wall

    def _on_schedule(self, msg: JointTrajectory) -> None:
        # The heading controller sends each command as a one-segment schedule (a, b, third).
        _, _, points = forcing_schedule_from_msg(msg)
        if points and len(points[0][1]) == 3:
            self.forcing = tuple(points[0][1])

    def _on_status(self, msg: String) -> None:
        try:
            self.status = json.loads(msg.data)
        except ValueError:
            pass

    @property
    def now(self) -> float:
        """Simulated time of the latest pose, s (0 before the first)."""
        return self.samples[-1][0] if self.samples else 0.0

    @property
    def achieved_factor(self) -> float:
        """Simulated seconds per wall second from the first pose to the latest (NaN before
        two)."""
        if self._first_wall is None or self._last_wall[0] <= self._first_wall[0]:
            return math.nan
        (w0, t0), (w1, t1) = self._first_wall, self._last_wall
        return (t1 - t0) / (w1 - w0)

    @property
    def goal(self) -> dict:
        """The goal the controller's latest status shows (empty if none)."""
        return (self.status or {}).get('goal') or {}

    # ---- waiting
    def spin_until(self, condition: Callable[[], bool], wall_timeout_s: float) -> bool:
        """Process messages until ``condition()`` holds (True) or ``wall_timeout_s`` passes
        (False); ``check`` runs between rounds."""
        deadline = time.monotonic() + wall_timeout_s
        while not condition():
            self._check()
            if time.monotonic() > deadline:
                return False
            self._executor.spin_once(timeout_sec=0.05)
        return True

    def wait_for(self, condition: Callable[[], bool], wall_timeout_s: float, what: str) -> None:
        """:meth:`spin_until`, with ``RuntimeError('timed out waiting for <what>')`` on time-out."""
        if not self.spin_until(condition, wall_timeout_s):
            raise RuntimeError(f'timed out waiting for {what}')

    def wait_for_nodes(self, wall_timeout_s: float = 30.0) -> None:
        """Wait until poses arrive and the controller subscribes to both goal topics."""
        self.wait_for(lambda: len(self.samples) > 2
                      and self._course_pub.get_subscription_count() > 0
                      and self._goal_pub.get_subscription_count() > 0,
                      wall_timeout_s, 'the nodes to start')

    # ---- goals
    def send_course_goal(self, course_rad: float) -> None:
        """Send a course goal (rad) until the controller's status shows it."""
        self._send_until_taken(
            lambda: self._course_pub.publish(Float64(data=course_rad)),
            lambda g: g.get('kind') == 'course'
            and abs(angle_difference(g.get('rad', math.nan), course_rad)) < 1e-9,
            f'course goal {math.degrees(course_rad) % 360:.0f}')

    def send_goal_point(self, x_m: float, y_m: float, frame_id: str) -> None:
        """Send a goal pose at ``(x_m, y_m)`` in ``frame_id`` until the controller shows it."""
        msg = pose_stamped_to_msg((x_m, y_m, 0.0), 0, frame_id)
        self._send_until_taken(lambda: self._goal_pub.publish(msg),
                               lambda g: g.get('kind') == 'pose'
                               and abs(g.get('x_m', math.nan) - x_m) < 1e-12,
                               'goal point')

    def _send_until_taken(self, publish: Callable[[], None], taken: Callable[[dict], bool],
                          what: str) -> None:
        # A message sent just after discovery can be lost (the subscriber may not have matched
        # the publisher yet): send until the controller's status shows the goal.
        deadline = time.monotonic()
        for _ in range(self.MAX_SENDS):
            publish()
            deadline += self.RESEND_PERIOD_S
            if self.spin_until(lambda: taken(self.goal), max(0.0, deadline - time.monotonic())):
                return
        raise RuntimeError(f'the controller did not take the {what}')


# --------------------------------------------------------------------------- measurements

def window(samples: Sequence[Sample], t_end: float, width_s: float
           ) -> tuple[Sample | None, Sample | None]:
    """The first sample at or after ``t_end - width_s`` and the last sample (None if none)."""
    first = next((s for s in samples if s[0] >= t_end - width_s), None)
    return first, (samples[-1] if samples else None)


def predicted_speed_um_s(robot, forcing, course_rad: float) -> float:
    """Speed (um/s) of the averaged model's stable state nearest ``course_rad`` under
    ``forcing``; NaN if there is no forcing or no stable state."""
    if forcing is None:
        return math.nan
    states = Simulator(robot, 'averaged', forcing=forcing).prediction().stable_states
    if not states:
        return math.nan
    best = min(states, key=lambda s: abs(angle_difference(s.course_rad, course_rad)))
    return best.speed_m_s * 1e6


def measure_course(samples: Sequence[Sample], robot, forcing, course_deg: float,
                   t_goal: float) -> GoalResult:
    """Measured course, speed and settling time of the course goal sent at ``t_goal``.

    The course at each sample is the direction travelled over the preceding :data:`WINDOW_S`
    (at least 90 % of it); the goal settled at the first time after which it stays within
    :data:`COURSE_TOLERANCE_DEG`.
    """
    since = [s for s in samples if s[0] >= t_goal]
    goal = math.radians(course_deg)
    tolerance = math.radians(COURSE_TOLERANCE_DEG)
    courses = []
    j = 0
    for t, x, y in since:
        while since[j][0] < t - WINDOW_S:
            j += 1
        if t - since[j][0] >= 0.9 * WINDOW_S:
            courses.append((t, math.atan2(y - since[j][2], x - since[j][1])))
    if not courses:
        return GoalResult('course', f'{course_deg:.1f} deg', 'no motion', False)
    t_end, c_end = courses[-1]
    settle = next((t for k, (t, _) in enumerate(courses)
                   if all(abs(angle_difference(c, goal)) < tolerance for _, c in courses[k:])),
                  math.nan)
    first, last = window(samples, t_end, WINDOW_S)
    speed = math.hypot(last[1] - first[1], last[2] - first[2]) / max(last[0] - first[0], 1e-9)
    return GoalResult('course', f'{course_deg:.1f} deg', f'{math.degrees(c_end) % 360:.2f} deg',
                      abs(angle_difference(c_end, goal)) <= tolerance,
                      predicted_speed_um_s(robot, forcing, goal), speed * 1e6, settle - t_goal)


# --------------------------------------------------------------------------- scenario steps

def drive_course(client: DemoClient, robot, course_deg: float, wall_per_sim: float,
                 say: Callable[..., None]) -> GoalResult:
    """Send a course goal, let the robot travel :data:`COURSE_TIME_S`, measure the course."""
    t_goal = client.now
    client.send_course_goal(math.radians(course_deg))
    say(f'[demo] t = {t_goal:7.1f} s: course goal {course_deg:.0f} deg')
    client.wait_for(lambda: client.now >= t_goal + COURSE_TIME_S,
                    COURSE_TIME_S * wall_per_sim * 5 + 20, f'course {course_deg}')
    r = measure_course(client.samples, robot, client.forcing, course_deg, t_goal)
    say(f'[demo]   reached {r.reached}, speed {r.measured_speed_um_s:.3f} um/s '
        f'(predicted {r.predicted_speed_um_s:.3f}), settled after {r.settle_s:.0f} s')
    return r


def drive_to_goal_point(client: DemoClient, frame_id: str, goal_tolerance_m: float,
                        wall_per_sim: float, say: Callable[..., None]) -> GoalResult:
    """Send a goal point ahead of the robot; wait until it stops there or
    :data:`GOAL_TIMEOUT_S` passes."""
    t0, x0, y0 = client.samples[-1]
    first, _ = window(client.samples, t0, WINDOW_S)
    bearing = math.atan2(y0 - first[2], x0 - first[1]) + GOAL_BEARING_FROM_COURSE_RAD
    gx = x0 + GOAL_DISTANCE_M * math.cos(bearing)
    gy = y0 + GOAL_DISTANCE_M * math.sin(bearing)
    client.send_goal_point(gx, gy, frame_id)
    say(f'[demo] t = {t0:7.1f} s: goal point ({gx * 1e6:.0f}, {gy * 1e6:.0f}) um')

    def distance() -> float:
        _, x, y = client.samples[-1]
        return math.hypot(x - gx, y - gy)

    def arrived() -> bool:
        f = client.forcing
        return (distance() <= goal_tolerance_m and f is not None
                and f[0] == 0.0 and f[1] == 0.0)

    client.spin_until(lambda: arrived() or client.now > t0 + GOAL_TIMEOUT_S,
                      GOAL_TIMEOUT_S * wall_per_sim * 5 + 20)
    ok = arrived()
    r = GoalResult('goal point', f'({gx * 1e6:.0f}, {gy * 1e6:.0f}) um',
                   f'{distance() * 1e6:.1f} um away, {"stopped" if ok else "not stopped"}', ok,
                   settle_s=client.now - t0)
    say(f'[demo]   {r.reached} after {r.settle_s:.0f} s')
    return r


def write_report(log_path: Path, report_dir: Path) -> subprocess.CompletedProcess:
    """``bd-report`` on the run's log: the plots in ``report_dir``."""
    return subprocess.run(['bd-report', str(log_path), '--out', str(report_dir)],
                          capture_output=True, text=True)


def print_table(results: Sequence[GoalResult]) -> None:
    """The table of goals: wanted against reached, predicted against measured speed, time."""
    head = ('goal', 'wanted', 'reached', 'speed pred. um/s', 'speed meas. um/s', 'time s', 'ok')

    def num(v, fmt):
        return '-' if math.isnan(v) else format(v, fmt)

    rows = [(r.kind, r.wanted, r.reached, num(r.predicted_speed_um_s, '.3f'),
             num(r.measured_speed_um_s, '.3f'), num(r.settle_s, '.0f'), 'yes' if r.ok else 'NO')
            for r in results]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = '  '.join('{:<%d}' % w for w in widths)
    print()
    print(line.format(*head))
    print(line.format(*('-' * w for w in widths)))
    for r in rows:
        print(line.format(*r))
    print()


def print_summary(results: Sequence[GoalResult], log_path: Path, report_dir: Path,
                  report: subprocess.CompletedProcess, exit_codes: Mapping[str, int]) -> int:
    """Print the table, the log and plot paths and the verdict; return the exit status (1 if a
    goal was missed, a node exited badly or the report failed)."""
    bad_exit = {n: c for n, c in exit_codes.items() if c not in (0, -signal.SIGINT)}
    print_table(results)
    print(f'log:     {log_path}')
    if report.returncode == 0:
        for png in sorted(report_dir.glob('*.png')):
            print(f'plot:    {png}')
    else:
        print(f'report failed: {report.stderr.strip().splitlines()[-1:]}')
    missed = [r for r in results if not r.ok]
    if bad_exit:
        print(f'nodes exited badly: {bad_exit}')
    if missed or bad_exit or report.returncode != 0:
        print(f'DEMO FAILED: {len(missed)} goal(s) missed')
        return 1
    print(f'demo passed: all {len(results)} goals reached')
    return 0


# --------------------------------------------------------------------------- the run

def node_commands(config: Path, log_path: Path, real_time_factor: float) -> dict[str, list[str]]:
    """The command line of each node, in :data:`NODE_NAMES` order: the configuration as
    shipped, the dynamics node owning ``/clock`` at ``real_time_factor``."""
    rtf = str(real_time_factor)
    commands = {
        'dynamics_node': ['dynamics_node', '--ros-args', '--params-file', str(config),
                          '-p', 'publish_clock:=true', '-p', f'real_time_factor:={rtf}'],
        'heading_controller_node': ['heading_controller_node', '--ros-args', '--params-file',
                                    str(config), '-p', 'use_sim_time:=true'],
        'recorder_node': ['recorder_node', '--ros-args', '-p', f'output:={log_path}',
                          '-p', 'use_sim_time:=true'],
    }
    return {name: commands[name] for name in NODE_NAMES}


def ros_environment() -> dict[str, str]:
    """The nodes' environment: a random ``ROS_DOMAIN_ID`` and localhost discovery unless set.
    The same two values go into this process's environment, for the demo's own node."""
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    return env


def run(args) -> int:
    """The scenario: start the nodes, drive each course and the goal point, stop the nodes,
    write the report, print the summary; return the exit status."""
    config = Path(args.config) if args.config else find_config()
    values = load_params_file(str(config), 'dynamics_node')
    goal_tolerance_m = load_params_file(str(config), 'heading_controller_node')['goal_tolerance_m']
    robot = robot_from_values(values)
    run_dir = Path(args.out or Path('runs') / datetime.datetime.now().strftime(
        'demo_%Y%m%d_%H%M%S')).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / 'log'
    wall_per_sim = 1.0 / args.real_time_factor
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    say(f'[demo] robot: spheres {robot.radius1_m * 1e6:.0f} um and {robot.radius2_m * 1e6:.0f} '
        f'um, {robot.rest_length_m * 1e3:.2f} mm apart, forcing at '
        f'{robot.omega_rad_s / (2 * math.pi):.0f} Hz; sim time x{args.real_time_factor}; '
        f'run dir {run_dir}')

    nodes = NodeProcesses(node_commands(config, log_path, args.real_time_factor), run_dir,
                          ros_environment())
    with nodes, DemoClient(nodes.check) as client:
        client.wait_for_nodes()
        results = [drive_course(client, robot, c, wall_per_sim, say) for c in COURSES_DEG]
        results.append(drive_to_goal_point(client, values['odom_frame_id'], goal_tolerance_m,
                                           wall_per_sim, say))
        say(f'[demo] simulated time ran at {client.achieved_factor:.1f}x the wall clock '
            f'(asked: {args.real_time_factor:g}x)')
    report_dir = run_dir / 'report'
    report = write_report(log_path, report_dir)
    status = print_summary(results, log_path, report_dir, report, nodes.exit_codes)
    from bd_ros.demo_cell import run_cell_scenario      # imported here: it imports this module
    return max(status, run_cell_scenario(run_dir, ros_environment(), say))


def main(argv=None) -> int:
    p = ArgumentParser(prog='bd-demo', description=__doc__.splitlines()[0])
    p.add_argument('--config', help='params file (default: the installed config/bd_ros.yaml)')
    p.add_argument('--out', help='run directory (default runs/demo_<time>)')
    p.add_argument('--real-time-factor', type=float, default=DEFAULT_REAL_TIME_FACTOR,
                   help=f'simulated seconds per wall second (default '
                        f'{DEFAULT_REAL_TIME_FACTOR:g})')
    p.add_argument('--quiet', action='store_true', help='only the final table')
    args = p.parse_args(argv)
    if not (math.isfinite(args.real_time_factor) and args.real_time_factor > 0):
        p.error(f'--real-time-factor must be a positive number, got {args.real_time_factor:g}')
    try:
        return run(args)
    except (RuntimeError, ValueError, FileNotFoundError) as exc:
        print(f'bd-demo: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
