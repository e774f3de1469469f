"""The demo's cell scenario: three robots of different build to the corners of a triangle.

Starts the recorder, the dynamics node simulating the cell of ``config/cell_steering.yaml``
and the cell controller as separate processes, sends the robots their corners (one ``goals``
message), and waits until the controller has every robot at its corner. Every distance is
measured from the cell's published ``poses``, not from what the controller says. It prints a
table like the single-robot goals', writes the log and ``bd-report``'s plots (all three paths in
one) and returns non-zero if a robot missed its goal.

Time is the product's own lockstep: the dynamics node owns ``/clock`` at up to 1000x real time
with ``lockstep``, so it stops at the end of each forcing schedule the controller sends until
the next plan arrives. The scenario therefore takes the same simulated time in every run,
whatever the machine's load, and runs as fast as the controller plans.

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

from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from std_msgs.msg import String

from bd_ros.config import load_params_file
from bd_ros.conversions import InputError, pose_array_from_msg, pose_array_to_msg, stamp_from_msg
from bd_ros.demo import ClientNode, GoalResult, NodeProcesses, find_config, print_table, write_report

__all__ = ['GOALS_FILE', 'triangle_goals', 'CELL_REAL_TIME_FACTOR', 'CellDemoClient', 'run_cell_scenario']

#: The file of each robot's goal, beside the cell's configuration: a corner 70 to 120 um
#: from the robot's start (robots start 4 mm apart, more than two robot lengths).
GOALS_FILE = 'cell_steering_goals.yaml'
#: A robot is at its corner within this distance, measured from the poses once the forcing
#: is zero (the controller stops at its goal_tolerance_m).
CORNER_OK_M = 10e-6
#: Simulated seconds of schedules the robots have to reach the corners.
CELL_TIMEOUT_S = 5000.0
#: Wall seconds the scenario may take at most (it needs well under a minute).
CELL_WALL_TIMEOUT_S = 300.0
#: The most simulated seconds per wall second (lockstep waits for each plan).
CELL_REAL_TIME_FACTOR = 1000.0
#: The nodes of the scenario, in the order they start (the recorder first).
CELL_NODE_NAMES = ('recorder_node', 'dynamics_node', 'cell_controller_node')
#: What the recorder keeps of the scenario.
CELL_TOPICS = ('poses', 'goals', 'forcing_schedule', 'forcing_applied', '/diagnostics', '/clock',
               'cell_controller_node/status')


class CellDemoClient(ClientNode):
    """The scenario's own node: sends the goals, reads the cell's ``poses`` and the
    controller's status. A context manager, like :class:`~bd_ros.demo.DemoClient`.

    Parameters
    ----------
    names : sequence of str
        The robots, in the cell's order.
    check : callable, optional
        Called while waiting; raises to stop (e.g. :meth:`NodeProcesses.check`).
    """

    def __init__(self, names: Sequence[str], check: Callable[[], None] = lambda: None):
        self.names = list(names)
        self._check = check
        #: Every received ``poses``: stamp (ns) -> [(x_m, y_m), ...] in robot order.
        self.samples: dict[int, list[tuple[float, float]]] = {}
        self.statuses: list[dict] = []

    def _create_node(self, context) -> Node:
        node = Node('bd_cell_demo', context=context)
        node.create_subscription(PoseArray, 'poses', self._on_poses, 1000)
        node.create_subscription(String, 'cell_controller_node/status', self._on_status, 1000)
        self._goals_pub = node.create_publisher(PoseArray, 'goals', 10)
        return node

    def _on_poses(self, msg: PoseArray) -> None:
        try:
            poses = pose_array_from_msg(msg)
        except InputError:
            return
        self.samples[stamp_from_msg(msg.header.stamp)] = [(x, y) for x, y, _ in poses]

    def _on_status(self, msg: String) -> None:
        try:
            self.statuses.append(json.loads(msg.data))
        except ValueError:
            pass

    @property
    def status(self) -> dict:
        return self.statuses[-1] if self.statuses else {}

    def spin_until(self, condition: Callable[[], bool], wall_timeout_s: float,
                   what: str) -> None:
        deadline = time.monotonic() + wall_timeout_s
        while not condition():
            self._check()
            if time.monotonic() > deadline:
                raise RuntimeError(f'timed out after {wall_timeout_s:g} s waiting for {what} '
                                   f'(last status: {json.dumps(self.status)[:500]})')
            self._executor.spin_once(timeout_sec=0.05)

    def start(self, wall_timeout_s: float = 30.0) -> None:
        """Wait until the controller reports on poses (it has discovered the dynamics node)."""
        self.spin_until(lambda: bool(self.samples) and self.status.get('mode') == 'idle',
                        wall_timeout_s, 'the cell nodes to start')

    def send_goals(self, goals: dict, frame_id: str) -> int:
        """Send every robot's goal (one message, resent until the controller's status shows
        them all); the index of the first status that does."""
        want = [list(goals[n]) for n in self.names]
        msg = pose_array_to_msg([(*goals[n], 0.0) for n in self.names], 0, frame_id)

        def taken():
            return any([r.get('goal') for r in s.get('robots', [])] == want
                       for s in self.statuses)
        for _ in range(10):
            self._goals_pub.publish(msg)
            try:
                self.spin_until(taken, 2.0, 'the controller taking the goals')
                break
            except RuntimeError:
                continue
        else:
            raise RuntimeError('the cell controller did not take the goals')
        return next(k for k, s in enumerate(self.statuses)
                    if [r.get('goal') for r in s.get('robots', [])] == want)

    def run_until_done(self, since: int, t_max_s: float, wall_timeout_s: float) -> dict:
        """The first status from index ``since`` on in which the controller stopped (every
        goal reached, or its best effort), or the last once ``t_max_s`` simulated seconds of
        schedules have run."""
        def done():
            return any(s.get('mode') in ('reached', 'best_effort')
                       or s.get('scheduled_time_s', 0.0) > t_max_s
                       for s in self.statuses[since:])
        self.spin_until(done, wall_timeout_s, 'the robots to reach their corners')
        return next(s for s in self.statuses[since:]
                    if s.get('mode') in ('reached', 'best_effort')
                    or s.get('scheduled_time_s', 0.0) > t_max_s)


def triangle_goals(names: Sequence[str]) -> dict[str, tuple[float, float]]:
    """The demo's goals, from the shipped goals file (what ``bd-sim --goals`` reads)."""
    from bd_ros.cli.sim_goals import load_goals_file
    return dict(zip(names, load_goals_file(str(find_config(GOALS_FILE)), names)))


def _commands(config: Path, log_path: Path) -> dict[str, list[str]]:
    params = ['--params-file', str(config)]
    commands = {
        'recorder_node': ['recorder_node', '--ros-args', '-p', f'output:={log_path}',
                          '-p', 'use_sim_time:=true',
                          '-p', f'topics:=[{", ".join(CELL_TOPICS)}]',
                          '-p', 'query_nodes:=[dynamics_node, cell_controller_node]'],
        'dynamics_node': ['dynamics_node', '--ros-args', *params, '-p', 'publish_clock:=true',
                          '-p', f'real_time_factor:={CELL_REAL_TIME_FACTOR}',
                          '-p', 'lockstep:=true'],
        'cell_controller_node': ['cell_controller_node', '--ros-args', *params,
                                 '-p', 'use_sim_time:=true'],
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
    with nodes, CellDemoClient(names, nodes.check) as client:
        client.start()
        goals = triangle_goals(names)
        k = client.send_goals(goals, dyn['odom_frame_id'])
        wall_goals = time.monotonic()
        st = client.run_until_done(k, CELL_TIMEOUT_S, CELL_WALL_TIMEOUT_S)
        reached = st.get('mode') == 'reached'
        stamp = int(round(st['stamp_s'] * 1e9))
        client.spin_until(lambda: stamp in client.samples, 10.0, 'the poses of the last update')
        ran_s = st.get('scheduled_time_s', math.nan)
        for name, (x, y) in zip(names, client.samples[stamp]):
            gx, gy = goals[name]
            d = math.hypot(x - gx, y - gy)
            results.append(GoalResult(f'cell {name}', f'({gx * 1e6:.0f}, {gy * 1e6:.0f}) um',
                                      f'{d * 1e6:.1f} um away', reached and d <= CORNER_OK_M,
                                      settle_s=ran_s))
        say(f'[demo]   {st.get("mode")} after {ran_s:.0f} simulated s of schedules '
            f'({time.monotonic() - wall_goals:.1f} s wall from the goals, '
            f'{time.monotonic() - wall0:.0f} s in all)')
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
