"""The demo's cell scenario: three robots of different build to the corners of a triangle.

Starts the recorder, the dynamics node simulating the cell of ``config/cell_steering.yaml``
and the cell controller as separate processes, sends each robot a goal at one corner of a
triangle, and waits until the controller stops the forcing. Every distance is measured from
the cell's published ``poses``, not from what the controller says. It prints a table like the
single-robot goals', writes the log and ``bd-report``'s plots (all three paths in one) and
returns non-zero if a robot missed its goal.

Simulated time is the demo's own ``/clock``, advanced in lockstep: by one dynamics tick once
the dynamics node has published the poses of its last tick due and the controller the status
of its last update due. A fresh plan takes the planner a good fraction of a wall second; with
the dynamics node's own fast clock that would be tens of simulated seconds of the old forcing
each time, so the run would depend on the machine's load. In lockstep the loop's delays are
those of a real-time run and the scenario runs as fast as the nodes do.

The single-robot demo (:mod:`bd_ros.demo`) calls :func:`run_cell_scenario` after its own
scenario; the pieces shared with it (:class:`~bd_ros.demo.NodeProcesses`, the table, the
report) are imported from there.
"""
from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Callable, Sequence

from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from bd_ros.config import load_params_file
from bd_ros.conversions import (InputError, pose_array_from_msg, pose_stamped_to_msg,
                                stamp_from_msg, stamp_to_msg)
from bd_ros.demo import ClientNode, GoalResult, NodeProcesses, find_config, print_table, write_report

__all__ = ['TRIANGLE_GOALS_M', 'caught_up', 'graph_up', 'CellDemoClient', 'run_cell_scenario']

#: Each robot's goal: the corners of a near-equilateral triangle (sides ~170 um) around the
#: robots' starts (r1 at the origin, r2 50 um along x, r3 50 um along y).
TRIANGLE_GOALS_M = {'r1': (100e-6, -35e-6), 'r2': (15e-6, 115e-6), 'r3': (-70e-6, -35e-6)}
#: A robot is at its corner within this distance, measured from the poses once the forcing
#: is zero (the controller stops at its goal_tolerance_m; the robots then stop a tick later):
#: the bound tests/test_cell_controller_node.py holds three robots to.
CORNER_OK_M = 10e-6
#: Simulated seconds the robots have to reach the corners (about 1,500 are needed).
CELL_TIMEOUT_S = 5000.0
#: The nodes of the scenario, in the order they start (the recorder first).
CELL_NODE_NAMES = ('recorder_node', 'dynamics_node', 'cell_controller_node')
#: What the recorder keeps of the scenario.
CELL_TOPICS = ('poses', 'forcing', 'forcing_applied', '/diagnostics', '/clock',
               'cell_controller_node/status')
#: Wall seconds the nodes may take to follow one step of the clock (a fresh plan included).
STEP_TIMEOUT_S = 20.0
#: The controller's planning budget in the scenario: the largest (every candidate of a fresh
#: plan is refined). The lockstep waits for each plan, so this costs wall time only; with the
#: shipped half second a loaded machine refines fewer candidates, the plans then depend on
#: the load, and a run can wander between poor fresh plans instead of following one.
LOCKSTEP_PLANNING_BUDGET_S = 60.0


def graph_up(statuses: Sequence[dict]) -> bool:
    """Whether the cell controller's statuses (oldest first) show it running on poses: a
    status after its first whose mode is not ``no_poses``."""
    return len(statuses) > 1 and statuses[-1].get('mode', 'no_poses') != 'no_poses'


def caught_up(clock_s: float, poses_stamp_s: float | None, status_stamp_s: float | None,
              tick_s: float, control_period_s: float) -> bool:
    """Whether the nodes have followed ``/clock`` to ``clock_s``: the latest poses are of the
    dynamics node's last tick due (within a tick before it) and the latest status of the
    controller's last update due (within a control period before it). Times in simulated
    seconds; ``None``: nothing received yet."""
    return (poses_stamp_s is not None and status_stamp_s is not None
            and poses_stamp_s > clock_s - tick_s - 1e-9
            and status_stamp_s > clock_s - control_period_s - 1e-9)


class CellDemoClient(ClientNode):
    """The scenario's own node: owns ``/clock`` (lockstep), sends goals, reads the cell's
    ``poses`` and the controller's status. A context manager, like
    :class:`~bd_ros.demo.DemoClient`.

    Parameters
    ----------
    names : sequence of str
        The robots, in the cell's order.
    tick_s, control_period_s : float
        The dynamics node's tick and the controller's update period [simulated s].
    check : callable, optional
        Called while waiting; raises to stop (e.g. :meth:`NodeProcesses.check`).
    """

    def __init__(self, names: Sequence[str], tick_s: float, control_period_s: float,
                 check: Callable[[], None] = lambda: None):
        self.names = list(names)
        self.tick_s, self.control_period_s = float(tick_s), float(control_period_s)
        self._check = check
        self.clock_s = 0.0
        #: Every received ``poses``: (simulated time s, [(x_m, y_m), ...] in robot order).
        self.samples: list[tuple[float, list[tuple[float, float]]]] = []
        self.statuses: list[dict] = []

    def _create_node(self, context) -> Node:
        node = Node('bd_cell_demo', context=context)
        node.create_subscription(PoseArray, 'poses', self._on_poses, 100)
        node.create_subscription(String, 'cell_controller_node/status', self._on_status, 100)
        self._clock_pub = node.create_publisher(Clock, '/clock', 10)
        self._goal_pubs = {n: node.create_publisher(PoseStamped, f'{n}/goal_pose', 10)
                           for n in self.names}
        return node

    def _on_poses(self, msg: PoseArray) -> None:
        try:
            poses = pose_array_from_msg(msg)
        except InputError:
            return
        self.samples.append((stamp_from_msg(msg.header.stamp) * 1e-9,
                             [(x, y) for x, y, _ in poses]))

    def _on_status(self, msg: String) -> None:
        try:
            self.statuses.append(json.loads(msg.data))
        except ValueError:
            pass

    @property
    def status(self) -> dict:
        return self.statuses[-1] if self.statuses else {}

    # ---- the clock
    def tick_clock(self) -> None:
        """``/clock`` one dynamics tick on."""
        self.clock_s += self.tick_s
        self._clock_pub.publish(Clock(clock=stamp_to_msg(int(round(self.clock_s * 1e9)))))

    def _caught_up(self) -> bool:
        return caught_up(self.clock_s, self.samples[-1][0] if self.samples else None,
                         self.status.get('stamp_s'), self.tick_s, self.control_period_s)

    def step(self) -> None:
        """One lockstep: the clock one tick on, then wait for both nodes to follow."""
        self.tick_clock()
        deadline = time.monotonic() + STEP_TIMEOUT_S
        while not self._caught_up():
            self._check()
            if time.monotonic() > deadline:
                raise RuntimeError(f'the nodes did not follow the clock to {self.clock_s:g} s')
            self._executor.spin_once(timeout_sec=0.05)

    def start(self, wall_timeout_s: float = 30.0) -> None:
        """Move the clock on at a few ticks per wall second until both nodes answer and the
        controller sees every robot's pose. Until the controller has discovered the dynamics
        node it reports ``no_poses``; lockstep then would not wait for it, and simulated time
        would run on without control."""
        deadline = time.monotonic() + wall_timeout_s
        next_tick = 0.0
        while not (self.samples and graph_up(self.statuses)):
            self._check()
            now = time.monotonic()
            if now > deadline:
                raise RuntimeError('timed out waiting for the cell nodes to start')
            if now >= next_tick:
                self.tick_clock()
                next_tick = now + 0.1
            self._executor.spin_once(timeout_sec=0.02)

    def run_until(self, condition: Callable[[dict], bool], t_max_s: float) -> bool:
        """Step until ``condition(status)`` holds for a new status (True) or the clock
        passes ``t_max_s`` (False)."""
        seen = len(self.statuses)
        while True:
            if any(condition(s) for s in self.statuses[seen:]):
                return True
            seen = len(self.statuses)
            if self.clock_s >= t_max_s:
                return False
            self.step()

    def send_goals(self, goals: dict, frame_id: str) -> float:
        """Send every robot's goal until the controller's status shows them all; return the
        simulated time it did."""
        want = [list(goals[n]) for n in self.names]
        for _ in range(20):
            for n, (x, y) in goals.items():
                self._goal_pubs[n].publish(pose_stamped_to_msg((x, y, 0.0), 0, frame_id))
            if self.run_until(lambda s: [r.get('goal') for r in s.get('robots', [])] == want,
                              self.clock_s + 10 * self.control_period_s):
                return self.status['stamp_s']
        raise RuntimeError('the cell controller did not take the goals')


def _commands(config: Path, log_path: Path) -> dict[str, list[str]]:
    params = ['--params-file', str(config), '-p', 'use_sim_time:=true']
    commands = {
        'recorder_node': ['recorder_node', '--ros-args', '-p', f'output:={log_path}',
                          '-p', 'use_sim_time:=true',
                          '-p', f'topics:=[{", ".join(CELL_TOPICS)}]',
                          '-p', 'query_nodes:=[dynamics_node, cell_controller_node]'],
        'dynamics_node': ['dynamics_node', '--ros-args', *params],
        'cell_controller_node': ['cell_controller_node', '--ros-args', *params,
                                 '-p', f'planning_budget_s:={LOCKSTEP_PLANNING_BUDGET_S}'],
    }
    return {name: commands[name] for name in CELL_NODE_NAMES}


def run_cell_scenario(run_dir: Path, env, say: Callable[..., None] = print,
                      config: Path | None = None) -> int:
    """Run the cell scenario in ``run_dir/cell`` (the nodes' output, the log in ``log``,
    the plots in ``report``) with the nodes' environment ``env``; print its table and verdict;
    return the exit status (1 if a robot missed its corner, a node exited badly or the report
    failed)."""
    config = config or find_config('cell_steering.yaml')
    dyn = load_params_file(str(config), 'dynamics_node')
    ctl = load_params_file(str(config), 'cell_controller_node')
    names = ctl['robots']
    cell_dir = Path(run_dir) / 'cell'
    cell_dir.mkdir(parents=True, exist_ok=True)
    log_path = cell_dir / 'log'
    say(f'[demo] cell: {len(names)} robots ({", ".join(names)}) in one fluid, one forcing; '
        'sent to the corners of a triangle')
    nodes = NodeProcesses(_commands(config, log_path), cell_dir, env)
    results: list[GoalResult] = []
    wall0 = time.monotonic()
    with nodes, CellDemoClient(names, 1.0 / dyn['update_rate_hz'],
                               1.0 / ctl['control_rate_hz'], nodes.check) as client:
        client.start()
        t0 = client.send_goals(TRIANGLE_GOALS_M, dyn['odom_frame_id'])
        reached = client.run_until(lambda s: s.get('mode') in ('reached', 'best_effort'),
                                   t0 + CELL_TIMEOUT_S)
        t_end, xy = client.samples[-1]
        for name, (x, y) in zip(names, xy):
            gx, gy = TRIANGLE_GOALS_M[name]
            d = math.hypot(x - gx, y - gy)
            results.append(GoalResult(f'cell {name}', f'({gx * 1e6:.0f}, {gy * 1e6:.0f}) um',
                                      f'{d * 1e6:.1f} um away', reached and d <= CORNER_OK_M,
                                      settle_s=t_end - t0))
        say(f'[demo]   {client.status.get("mode")} after {t_end - t0:.0f} simulated s '
            f'({time.monotonic() - wall0:.0f} s wall)')
    report_dir = cell_dir / 'report'
    report = write_report(log_path, report_dir)
    print_table(results)
    print(f'log:     {log_path}')
    if report.returncode == 0:
        for png in sorted(report_dir.glob('*.png')):
            print(f'plot:    {png}')
    else:
        print(f'report failed: {report.stderr.strip().splitlines()[-1:]}')
    bad_exit = {n: c for n, c in nodes.exit_codes.items() if c not in (0, -signal.SIGINT)}
    if bad_exit:
        print(f'nodes exited badly: {bad_exit}')
    missed = [r for r in results if not r.ok]
    if missed or bad_exit or report.returncode != 0:
        print(f'CELL DEMO FAILED: {len(missed)} robot(s) missed their corner')
        return 1
    print(f'cell demo passed: all {len(results)} robots at their corners')
    return 0
