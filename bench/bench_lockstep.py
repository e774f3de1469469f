"""Benchmark: the cell's closed loop in lockstep, through real processes and DDS.

For N = 2, 3 and 5 robots of distinct build (bench_ensemble.py's builds and seeded goal sets),
the recorder, the dynamics node (``publish_clock``, ``lockstep``, at most ``--factor`` times
real time) and the cell controller run as separate processes, as the demo runs them; the goals
go out in one ``goals`` message and the run ends when the controller reports every robot
within 5 um. Printed per N: simulated seconds of schedules per wall second, and the shares of
the wall time spent planning (the controller's ``planning_time_s`` summed), waiting in all (the
dynamics node's ``lockstep_wait_s``: planning plus the messages there and back) and stepping
(the rest: the dynamics node integrating and publishing). The baseline, measured in the same
run: the dynamics node alone on the same cell, no controller and no lockstep, at the same
factor (simulated seconds per wall second from its ``/clock``). Last, the demo's three-robot
triangle (``config/cell_steering.yaml``, as ``./quickstart.sh demo`` runs it): wall time from
the goals to the corners.

Run: ``python bench/bench_lockstep.py [--factor 1000] [--seed 0]`` (with the quick start's
environment: ``./quickstart.sh shell -c 'python bench/bench_lockstep.py'``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import yaml  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from bd_ros.conversions import stamp_from_msg  # noqa: E402
from bd_ros.demo.cell import triangle_goals  # noqa: E402
from bd_ros.demo.client import CellDemoClient  # noqa: E402
from bd_ros.demo.processes import NodeProcesses, ros_environment  # noqa: E402
from bench_ensemble import BUILDS, scenario  # noqa: E402

UM = 1e-6


class Client(CellDemoClient):
    """The demo's cell client, also reading the dynamics node's diagnostics and /clock."""

    def __init__(self, names, check=lambda: None):
        super().__init__(names, check)
        self.dynamics: list[tuple[float, dict]] = []     # (wall s, the cell's status values)
        self.clock: list[tuple[float, float]] = []      # (wall s, simulated s)

    def _create_node(self, context):
        node = super()._create_node(context)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        node.create_subscription(Clock, '/clock', self._on_clock, 100)
        return node

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name.endswith(': cell'):
                self.dynamics.append((time.monotonic(),
                                      {kv.key: kv.value for kv in st.values}))

    def _on_clock(self, msg):
        self.clock.append((time.monotonic(), stamp_from_msg(msg.clock) * 1e-9))


def cell_params(n: int, seed: int) -> tuple[dict, dict]:
    starts, goals = scenario(n, seed)
    names = [f'r{i + 1}' for i in range(n)]
    dyn = {'robots': names, 'update_rate_hz': 1.0, 'robot_topics': False,
           'marker_rate_hz': 0.0, 'path_rate_hz': 0.0, 'diagnostics_rate_hz': 1.0}
    ctl = {'robots': list(names), 'control_rate_hz': 1.0, 'goal_tolerance_m': 5 * UM}
    for name, (r1, r2, k), (x, y, h) in zip(names, BUILDS, starts):
        build = {'radius1_m': r1 * UM, 'radius2_m': r2 * UM, 'stiffness_scale': k}
        dyn[name] = dict(build, initial_x_m=x, initial_y_m=y, initial_heading_rad=h)
        ctl[name] = dict(build)
    return ({'dynamics_node': {'ros__parameters': dyn},
             'cell_controller_node': {'ros__parameters': ctl}}, dict(zip(names, goals)))


def commands(config: Path, factor: float, log: Path, controller: bool) -> dict:
    params = ['--params-file', str(config)]
    out = {'dynamics_node': ['dynamics_node', '--ros-args', *params, '-p', 'publish_clock:=true',
                             '-p', f'real_time_factor:={factor}',
                             '-p', f'lockstep:={"true" if controller else "false"}']}
    if controller:
        out = {'recorder_node': ['recorder_node', '--ros-args', '-p', f'output:={log}',
                                 '-p', 'use_sim_time:=true'],
               **out,
               'cell_controller_node': ['cell_controller_node', '--ros-args', *params,
                                        '-p', 'use_sim_time:=true']}
    return out


def run_loop(config: Path, goals: dict, names, factor: float, work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    nodes = NodeProcesses(commands(config, factor, work / 'log', True), work,
                          ros_environment())
    with nodes, Client(names, nodes.check) as client:
        client.start(60.0)
        client.wait_for(lambda: client.dynamics, 10.0, 'the dynamics node\'s diagnostics')
        wall0 = time.monotonic()
        d0 = client.dynamics[-1]
        k = client.send_goals(goals, 'odom')
        st = client.run_until_done(k, 20000.0, 600.0)
        wall = time.monotonic() - wall0
        done = time.monotonic()
        client.wait_for(lambda: client.dynamics[-1][0] > done, 10.0, 'diagnostics')
        d1 = client.dynamics[-1]
        # Wall time spent waiting between the two diagnostics around the run.
        waited = float(d1[1]['lockstep_wait_s']) - float(d0[1]['lockstep_wait_s'])
        span = d1[0] - d0[0]
    end = client.statuses.index(st) + 1
    planning = sum(s.get('planning_time_s', 0.0) for s in client.statuses[k:end])
    return {'mode': st.get('mode'), 'sim_s': st.get('scheduled_time_s', math.nan),
            'wall_s': wall, 'planning_s': planning, 'wait_share': waited / span,
            'updates': end - k,
            'errors_um': [r['distance_to_goal_m'] / UM for r in st.get('robots', [])]}


def run_alone(config: Path, names, factor: float, work: Path, span_s: float = 3.0) -> float:
    work.mkdir(parents=True, exist_ok=True)
    nodes = NodeProcesses(commands(config, factor, work / 'log', False), work,
                          ros_environment())
    with nodes, Client(names, nodes.check) as client:
        client.wait_for(lambda: len(client.clock) > 10, 60.0, 'the clock')
        t_end = time.monotonic() + span_s
        client.wait_for(lambda: time.monotonic() > t_end, span_s + 5.0, 'the span')
    (w0, s0), (w1, s1) = client.clock[5], client.clock[-1]
    return (s1 - s0) / (w1 - w0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--factor', type=float, default=1000.0)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--sizes', type=int, nargs='+', default=[2, 3, 5])
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix='bench_lockstep_'))
    print(f'closed loop in lockstep at most {args.factor:g}x (recorder, dynamics node, cell '
          f'controller as processes), goal sets of bench_ensemble.py seed {args.seed}')
    print(f'{"N":>3} {"mode":>9} {"sim s":>8} {"wall s":>7} {"sim/wall":>9} {"planning":>9} '
          f'{"waiting":>8} {"stepping":>9} {"updates":>8} {"alone sim/wall":>15} '
          f'{"max error um":>13}')
    for n in args.sizes:
        doc, goals = cell_params(n, args.seed)
        work = tmp / f'n{n}'
        work.mkdir()
        config = work / 'cell.yaml'
        config.write_text(yaml.safe_dump(doc))
        names = doc['dynamics_node']['ros__parameters']['robots']
        r = run_loop(config, goals, names, args.factor, work / 'loop')
        alone = run_alone(config, names, args.factor, work / 'alone')
        wall = r['wall_s']
        print(f'{n:3d} {r["mode"]:>9} {r["sim_s"]:8.0f} {wall:7.1f} {r["sim_s"] / wall:9.1f} '
              f'{r["planning_s"] / wall:9.0%} {r["wait_share"]:8.0%} '
              f'{1 - r["wait_share"]:9.0%} {r["updates"]:8d} {alone:15.0f} '
              f'{max(r["errors_um"]):13.2f}')
    # The demo's triangle, as the demo runs it.
    config = ROOT / 'config' / 'cell_steering.yaml'
    names = ['r1', 'r2', 'r3']
    work = tmp / 'triangle'
    r = run_loop(config, triangle_goals(names), names, args.factor, work)
    print(f'demo triangle (config/cell_steering.yaml): {r["mode"]} after {r["sim_s"]:.0f} '
          f'simulated s of schedules in {r["wall_s"]:.1f} s of wall time ({r["updates"]} '
          f'updates, planning {r["planning_s"] / r["wall_s"]:.0%} of it); errors '
          f'{json.dumps([round(e, 2) for e in r["errors_um"]])} um')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
