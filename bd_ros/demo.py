"""bd-demo: the whole product, end to end, in under a minute of wall time.

Starts the dynamics node, the heading controller and the recorder as separate processes (as
``ros2 run`` would), in simulated time owned by the dynamics node (``publish_clock``) at a high
real-time factor, and runs a scenario: straight travel on three courses that need different
forcings (one a reversal), then a goal point. It measures every goal itself from the published
pose (not from what the controller says), prints a table, writes the log and the report's plots,
and exits non-zero if any goal was missed.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from bd_ros.config import load_params_file, robot_from_values
from bd_ros.core.averaged import wrap_angle
from bd_ros.core.simulator import Simulator

#: Courses of the scenario, degrees: the second reverses the first; the third needs yet
#: another forcing.
COURSES_DEG = (60.0, 240.0, 150.0)
COURSE_TOLERANCE_DEG = 1.0
#: Simulated seconds given to each course goal, and the window over which the travel direction
#: is measured (several linear time constants of the default robot, ~25 s).
COURSE_TIME_S = 450.0
WINDOW_S = 40.0
GOAL_DISTANCE_M = 100e-6
GOAL_TIMEOUT_S = 1500.0


def find_config(name: str = 'bd_ros.yaml') -> Path:
    """The installed ``share/bd_ros/config`` file, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        p = Path(get_package_share_directory('bd_ros')) / 'config' / name
        if p.is_file():
            return p
    except Exception:  # not in an ament index (e.g. a pip editable install)
        pass
    p = Path(__file__).resolve().parent.parent / 'config' / name
    if not p.is_file():
        raise FileNotFoundError(f'cannot find config/{name}')
    return p


@dataclass
class GoalResult:
    kind: str
    wanted: str
    reached: str
    ok: bool
    predicted_speed_um_s: float = math.nan
    measured_speed_um_s: float = math.nan
    settle_s: float = math.nan


@dataclass
class Track:
    """Pose samples (sim time, x, y, yaw) and the last forcing command seen."""

    samples: list = field(default_factory=list)
    forcing: tuple | None = None
    status: dict | None = None

    def window(self, t_end: float, width: float):
        first = next((s for s in self.samples if s[0] >= t_end - width), None)
        last = self.samples[-1] if self.samples else None
        return first, last


def _spawn(cmd: list[str], log: Path, env: dict) -> subprocess.Popen:
    f = open(log, 'w')
    return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def run(args) -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64, Float64MultiArray, String

    from bd_ros.conversions import yaw_from_msg

    config = Path(args.config) if args.config else find_config()
    values = load_params_file(str(config), 'dynamics_node')
    goal_tolerance = load_params_file(str(config), 'heading_controller_node')['goal_tolerance_m']
    robot = robot_from_values(values)
    run_dir = Path(args.out or Path('runs') / datetime.datetime.now().strftime(
        'demo_%Y%m%d_%H%M%S')).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / 'log'

    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    rtf = str(args.real_time_factor)
    procs = {
        # Rates are in simulated time: at a real-time factor of 100, 2 Hz is 200 ticks per
        # wall second. The robot's time constants are tens of simulated seconds.
        'dynamics_node': ['dynamics_node', '--ros-args', '--params-file', str(config),
                          '-p', 'publish_clock:=true', '-p', f'real_time_factor:={rtf}',
                          '-p', 'update_rate_hz:=2.0', '-p', 'marker_rate_hz:=0.5',
                          '-p', 'path_rate_hz:=0.5', '-p', 'diagnostics_rate_hz:=0.2'],
        'heading_controller_node': ['heading_controller_node', '--ros-args', '--params-file',
                                    str(config), '-p', 'use_sim_time:=true',
                                    '-p', 'control_rate_hz:=2.0'],
        'recorder_node': ['recorder_node', '--ros-args', '-p', f'output:={log_path}',
                          '-p', 'use_sim_time:=true'],
    }
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    say(f'[demo] robot: spheres {robot.radius1_m * 1e6:.0f} um and {robot.radius2_m * 1e6:.0f} '
        f'um, {robot.rest_length_m * 1e3:.2f} mm apart, forcing at '
        f'{robot.omega_rad_s / (2 * math.pi):.0f} Hz; sim time x{rtf}; run dir {run_dir}')
    started = {}
    results: list[GoalResult] = []
    rclpy.init()
    node = Node('bd_demo', parameter_overrides=[Parameter('use_sim_time', value=True)])
    try:
        # The recorder first, so that it sees every topic from the start.
        for name in ('recorder_node', 'dynamics_node', 'heading_controller_node'):
            started[name] = _spawn(procs[name], run_dir / f'{name}.out', env)
        track = Track()

        def on_pose(msg):
            t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            track.samples.append((t, msg.pose.position.x, msg.pose.position.y,
                                  yaw_from_msg(msg.pose.orientation)))

        def on_forcing(msg):
            track.forcing = tuple(msg.data)

        def on_status(msg):
            try:
                track.status = json.loads(msg.data)
            except ValueError:
                pass

        node.create_subscription(PoseStamped, 'pose', on_pose, 50)
        node.create_subscription(Float64MultiArray, 'forcing', on_forcing, 10)
        node.create_subscription(String, 'heading_controller_node/status', on_status, 10)
        course_pub = node.create_publisher(Float64, 'course_goal', 10)
        goal_pub = node.create_publisher(PoseStamped, 'goal_pose', 10)

        def spin_until(cond, wall_timeout: float, what: str):
            deadline = time.monotonic() + wall_timeout
            while not cond():
                for name, p in started.items():
                    if p.poll() is not None:
                        raise RuntimeError(f'{name} exited with status {p.returncode}; see '
                                           f'{run_dir / (name + ".out")}')
                if time.monotonic() > deadline:
                    raise RuntimeError(f'timed out waiting for {what}')
                rclpy.spin_once(node, timeout_sec=0.05)

        def now() -> float:
            return track.samples[-1][0] if track.samples else 0.0

        def send_goal(publish, taken, what: str):
            # A message sent just after discovery can be lost (the subscriber may not have
            # matched the publisher yet): send until the controller's status shows the goal.
            deadline = time.monotonic()
            for _ in range(40):
                publish()
                deadline += 0.5
                try:
                    spin_until(lambda: taken((track.status or {}).get('goal') or {}),
                               max(0.0, deadline - time.monotonic()), what)
                    return
                except RuntimeError as exc:
                    if 'timed out' not in str(exc):
                        raise
            raise RuntimeError(f'the controller did not take the {what}')

        spin_until(lambda: len(track.samples) > 2 and
                   course_pub.get_subscription_count() > 0 and
                   goal_pub.get_subscription_count() > 0, 30.0, 'the nodes to start')
        wall_per_sim = 1.0 / float(rtf)
        for course_deg in COURSES_DEG:
            t_goal = now()
            want = math.radians(course_deg)
            send_goal(lambda: course_pub.publish(Float64(data=want)),
                      lambda g: g.get('kind') == 'course' and abs(
                          wrap_angle(g.get('rad', math.nan) - want)) < 1e-9,
                      f'course goal {course_deg}')
            say(f'[demo] t = {t_goal:7.1f} s: course goal {course_deg:.0f} deg')
            spin_until(lambda: now() >= t_goal + COURSE_TIME_S,
                       COURSE_TIME_S * wall_per_sim * 5 + 20, f'course {course_deg}')
            results.append(_course_result(track, robot, values, course_deg, t_goal))
            r = results[-1]
            say(f'[demo]   reached {r.reached}, speed {r.measured_speed_um_s:.3f} um/s '
                f'(predicted {r.predicted_speed_um_s:.3f}), settled after {r.settle_s:.0f} s')
        # A goal point ahead on the current course.
        t0, x0, y0, _ = track.samples[-1]
        first, _ = track.window(t0, WINDOW_S)
        c = math.atan2(y0 - first[2], x0 - first[1])
        gx, gy = x0 + GOAL_DISTANCE_M * math.cos(c + 0.6), y0 + GOAL_DISTANCE_M * math.sin(c + 0.6)
        goal = PoseStamped()
        goal.header.frame_id = values['odom_frame_id']
        goal.pose.position.x, goal.pose.position.y = gx, gy
        goal.pose.orientation.w = 1.0
        send_goal(lambda: goal_pub.publish(goal),
                  lambda g: g.get('kind') == 'pose' and abs(g.get('x_m', math.nan) - gx) < 1e-12,
                  'goal point')
        say(f'[demo] t = {t0:7.1f} s: goal point ({gx * 1e6:.0f}, {gy * 1e6:.0f}) um')

        def arrived():
            _, x, y, _ = track.samples[-1]
            f = track.forcing
            return (math.hypot(x - gx, y - gy) <= goal_tolerance and f is not None
                    and f[0] == 0.0 and f[1] == 0.0)

        try:
            spin_until(lambda: arrived() or now() > t0 + GOAL_TIMEOUT_S,
                       GOAL_TIMEOUT_S * wall_per_sim * 5 + 20, 'the goal point')
        except RuntimeError:
            pass
        _, x, y, _ = track.samples[-1]
        dist = math.hypot(x - gx, y - gy)
        results.append(GoalResult('goal point', f'({gx * 1e6:.0f}, {gy * 1e6:.0f}) um',
                                  f'{dist * 1e6:.1f} um away, '
                                  f'{"stopped" if arrived() else "not stopped"}', arrived(),
                                  settle_s=now() - t0))
        say(f'[demo]   {results[-1].reached} after {now() - t0:.0f} s')
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        codes = {n: _stop(started[n]) for n in ('heading_controller_node', 'dynamics_node',
                                                 'recorder_node') if n in started}
    bad_exit = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
    report_dir = run_dir / 'report'
    rep = subprocess.run(['bd-report', str(log_path), '--out', str(report_dir)],
                         capture_output=True, text=True)
    _print_table(results)
    print(f'log:     {log_path}')
    if rep.returncode == 0:
        for png in sorted(report_dir.glob('*.png')):
            print(f'plot:    {png}')
    else:
        print(f'report failed: {rep.stderr.strip().splitlines()[-1:]}')
    missed = [r for r in results if not r.ok]
    if bad_exit:
        print(f'nodes exited badly: {bad_exit}')
    if missed or bad_exit or rep.returncode != 0:
        print(f'DEMO FAILED: {len(missed)} goal(s) missed')
        return 1
    print(f'demo passed: all {len(results)} goals reached')
    return 0


def _course_result(track: Track, robot, values, course_deg: float, t_goal: float) -> GoalResult:
    """Measured course, speed and settling time of one course goal, from the pose samples."""
    samples = [s for s in track.samples if s[0] >= t_goal]
    goal = math.radians(course_deg)
    courses = []
    j = 0
    for i, (t, x, y, _) in enumerate(samples):
        while samples[j][0] < t - WINDOW_S:
            j += 1
        if t - samples[j][0] >= 0.9 * WINDOW_S:
            courses.append((t, math.atan2(y - samples[j][2], x - samples[j][1])))
    if not courses:
        return GoalResult('course', f'{course_deg:.1f} deg', 'no motion', False)
    t_end, c_end = courses[-1]
    err = abs(wrap_angle(c_end - goal))
    settle = next((t for k, (t, _) in enumerate(courses)
                   if all(abs(wrap_angle(c - goal)) < math.radians(COURSE_TOLERANCE_DEG)
                          for _, c in courses[k:])), math.nan)
    first, last = track.window(t_end, WINDOW_S)
    speed = math.hypot(last[1] - first[1], last[2] - first[2]) / max(last[0] - first[0], 1e-9)
    predicted = math.nan
    if track.forcing is not None:
        sim = Simulator(robot, 'averaged', forcing=track.forcing)
        states = sim.prediction().stable_states
        if states:
            best = min(states, key=lambda s: abs(wrap_angle(s.course_rad - goal)))
            predicted = best.speed_m_s * 1e6
    return GoalResult('course', f'{course_deg:.1f} deg',
                      f'{math.degrees(c_end) % 360:.2f} deg', err <= math.radians(
                          COURSE_TOLERANCE_DEG), predicted, speed * 1e6, settle - t_goal)


def _print_table(results: list[GoalResult]) -> None:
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='bd-demo', description=__doc__.splitlines()[0])
    p.add_argument('--config', help='params file (default: the installed config/bd_ros.yaml)')
    p.add_argument('--out', help='run directory (default runs/demo_<time>)')
    p.add_argument('--real-time-factor', type=float, default=60.0,
                   help='simulated seconds per wall second (default 60)')
    p.add_argument('--quiet', action='store_true', help='only the final table')
    args = p.parse_args(argv)
    try:
        return run(args)
    except (RuntimeError, ValueError, FileNotFoundError) as exc:
        print(f'bd-demo: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
