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

``bd-demo`` (:mod:`bd_ros.demo.run`) runs :func:`run_cell_scenario` after the single-robot
scenario (:mod:`bd_ros.demo.robot`).
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable

from bd_ros.config import load_params_file
from bd_ros.core.world.build import cell_robots_from_values
from bd_ros.demo.client import CellDemoClient
from bd_ros.demo.processes import NodeProcesses, find_config
from bd_ros.demo.report import GoalResult, print_summary, write_report

__all__ = ['GOALS_FILE', 'triangle_goals', 'CELL_REAL_TIME_FACTOR', 'run_cell_scenario']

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



def closest_approach_text(names, rest_lengths_m, samples) -> str:
    """How close two robots came in the poses received (``samples``: stamp [ns] -> the robots'
    ``(x, y)``), and the pairs that came closer than their rest length, if any."""
    import numpy as np

    from bd_ros.core.world.proximity import Proximity
    prox = Proximity(names)
    for stamp in sorted(samples):
        prox.update(np.array(samples[stamp]), rest_lengths_m, stamp * 1e-9)
    v = prox.values()
    if not math.isfinite(v['closest_approach_m']):
        return 'closest approach of two robots: no poses'
    text = (f'closest approach of two robots: {v["closest_approach_m"] * 1e3:.2f} mm '
            f'({v["closest_approach_pair"]} at {v["closest_approach_time_s"]:.0f} s)')
    if v['overlapping_pairs_seen']:
        text += f'; closer than their rest length: {v["overlapping_pairs"]}'
    return text


def triangle_goals(names) -> dict[str, tuple[float, float]]:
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
        client.wait_for(lambda: stamp in client.samples, 10.0, 'the poses of the last update')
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
        rest = [r.build.rest_length_m for r in cell_robots_from_values(dyn)]
        say('[demo]   ' + closest_approach_text(names, rest, client.samples))
    report_dir = cell_dir / 'report'
    report = write_report(log_path, report_dir)
    return print_summary(results, log_path, report_dir, report, nodes.exit_codes,
                         failed='CELL DEMO FAILED: {missed} robot(s) missed their corner',
                         passed='cell demo passed: all {total} robots at their corners')
