"""The demo's single-robot scenario: straight travel on three courses that need different
forcings (one a reversal), then a goal point, with the shipped configuration.

:class:`RobotScenario` starts the dynamics node, the heading controller and the recorder
(:func:`node_commands`), in simulated time owned by the dynamics node (``publish_clock``) at a
high real-time factor, drives each course (:func:`drive_course`) and the goal point
(:func:`drive_to_goal_point`), and prints the table, the log and the report's plots. Every goal
is measured from the published pose (:func:`measure_course`), not from what the controller
says.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from bd_ros.config import load_params_file, robot_from_values
from bd_ros.core.model.angles import angle_difference
from bd_ros.core.world.simulator import Simulator
from bd_ros.demo.client import DemoClient, Sample
from bd_ros.demo.processes import NodeProcesses, ros_environment
from bd_ros.demo.report import GoalResult, print_summary, write_report

__all__ = ['COURSES_DEG', 'DEFAULT_REAL_TIME_FACTOR', 'NODE_NAMES', 'RobotScenario',
           'node_commands', 'measure_course', 'drive_course', 'drive_to_goal_point']

#: Courses of the scenario, degrees: the second reverses the first; the third needs yet
#: another forcing.
COURSES_DEG = (60.0, 240.0, 150.0)
#: A course goal is reached when the measured course is this close to it (degrees).
COURSE_TOLERANCE_DEG = 1.0
#: Simulated seconds given to each course goal, and the window over which the travel direction
#: is measured: 100 s, long against the robot's turning (time constants of a few to ~25 s) and
#: against its thermal diffusion at room temperature (about 1 um in 100 s, across some 65 um
#: of travel).
COURSE_TIME_S = 400.0
WINDOW_S = 100.0
#: The goal point: this far from the robot, at this angle (CCW) from its course at the time.
GOAL_DISTANCE_M = 100e-6
GOAL_BEARING_FROM_COURSE_RAD = 0.6
#: Simulated seconds the robot has to reach the goal point and stop there.
GOAL_TIMEOUT_S = 1500.0
#: Simulated seconds per wall second: the scenario (three courses of 400 s and the goal point,
#: some 1500 to 2000 simulated seconds) in a quarter of a minute of wall time.
DEFAULT_REAL_TIME_FACTOR = 100.0
#: The nodes, in the order they start (the recorder first, so that it sees every topic from
#: the start); they stop in the reverse order.
NODE_NAMES = ('recorder_node', 'dynamics_node', 'heading_controller_node')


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
    """Send a course goal, let the robot travel :data:`COURSE_TIME_S` from when the
    controller showed it, measure the course."""
    t_goal = client.send_course_goal(math.radians(course_deg))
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
    client.drain()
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


@dataclass
class RobotScenario:
    """The scenario with the robot and controller of a params file (sections
    ``dynamics_node`` and ``heading_controller_node``); :meth:`load` reads it, :meth:`run`
    runs it."""

    config: Path
    values: dict[str, Any]
    goal_tolerance_m: float
    robot: Any                  # core.model.params.RobotParams

    @classmethod
    def load(cls, config: Path) -> RobotScenario:
        """Read the params file (``ValueError`` or ``FileNotFoundError`` if it is bad)."""
        values = load_params_file(str(config), 'dynamics_node')
        tolerance = load_params_file(str(config), 'heading_controller_node')['goal_tolerance_m']
        return cls(config, values, tolerance, robot_from_values(values))

    def run(self, run_dir: Path, real_time_factor: float, say: Callable[..., None]) -> int:
        """Start the nodes, drive each course and the goal point, stop the nodes, write the
        report in ``run_dir`` (the log in ``log``, the plots in ``report``), print the
        summary; return the exit status."""
        robot = self.robot
        log_path = run_dir / 'log'
        wall_per_sim = 1.0 / real_time_factor
        say(f'[demo] robot: spheres {robot.radius1_m * 1e6:.0f} um and '
            f'{robot.radius2_m * 1e6:.0f} um, {robot.rest_length_m * 1e3:.2f} mm apart, '
            f'forcing at {robot.omega_rad_s / (2 * math.pi):.0f} Hz; sim time '
            f'x{real_time_factor}; run dir {run_dir}')
        nodes = NodeProcesses(node_commands(self.config, log_path, real_time_factor), run_dir,
                              ros_environment())
        with nodes, DemoClient(nodes.check) as client:
            client.wait_for_nodes()
            results = [drive_course(client, robot, c, wall_per_sim, say) for c in COURSES_DEG]
            results.append(drive_to_goal_point(client, self.values['odom_frame_id'],
                                               self.goal_tolerance_m, wall_per_sim, say))
            say(f'[demo] simulated time ran at {client.achieved_factor:.1f}x the wall clock '
                f'(asked: {real_time_factor:g}x)')
        report_dir = run_dir / 'report'
        report = write_report(log_path, report_dir)
        return print_summary(results, log_path, report_dir, report, nodes.exit_codes)
