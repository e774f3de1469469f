"""``bd-sim --config CELL.yaml --goals GOALS.yaml``: the cell and its controller in one process.

The plant is the cell of the file's ``dynamics_node`` section (its builds, noise and seeds), the
planner the one ``cell_controller_node`` builds from the file's ``cell_controller_node`` section
(its model of the robots, bounds, tolerance, horizon and budget), and the loop between them the
nodes' own in lockstep (:class:`~bd_ros.core.loops.ensemble_loop.ScheduleLoop`): plans sent as
forcing schedules, executed by the dynamics node's tick, re-planned from the poses at each end.
So it gives what the two nodes give in lockstep, without ROS, as fast as the machine goes.

GOALS.yaml maps robot names to goal positions in metres::

    r1: [100.0e-6, -35.0e-6]
    r2: [15.0e-6, 115.0e-6]

A robot not named has no goal (the planner holds it near its start). The summary gives, per
robot, the final distance to its goal and whether and when (simulated seconds) it was first
within the tolerance; the simulated time to all goals, the closest approach of any two robots
at an update, and the planning time (wall seconds per update and in all).

``--log PATH`` writes the run as the nodes' cell log as well (:mod:`bd_ros.cli.goals_log`: the
``poses`` of every dynamics tick, the ``goals``, ``forcing_applied``, the schedules, the
controller's status and the file's two sections as run), which ``bd-report PATH`` draws as a log
of the nodes: every robot's path and goal, and the forcing against time. The path is checked
before the run: an unwritable one is a one-line ``ValueError`` (exit 2) and nothing is written.
"""
from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np

from bd_ros.cli.sim_case import check_file_run
from bd_ros.common import json_safe

__all__ = ['load_goals_file', 'run_goals', 'text_goals', 'dumps']

#: Longest run: simulated seconds of schedules (``--duration`` overrides it).
DEFAULT_T_MAX_S = 20000.0
#: Flags a goals run cannot honour (the file gives the robots, the planner the forcing).
_NOT_WITH_GOALS = ('a', 'b', 'stiffness', 'rod_amplitude', 'forcing_file', 'schedule', 'robot',
                   'x', 'y', 'heading', 'eps', 'delta', 'alpha', 'R1', 'R2', 'k', 'runs')


def load_goals_file(path: str, names) -> list[tuple[float, float] | None]:
    """The goals of ``names`` (in order) from a YAML mapping of robot names to ``[x_m, y_m]``;
    ``ValueError`` (one line, naming the file) for a bad one or an unknown robot."""
    from bd_ros.config import read_yaml
    doc = read_yaml(path)
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f'{path}: a goals file maps robot names to [x_m, y_m]')
    unknown = sorted(set(doc) - set(names))
    if unknown:
        raise ValueError(f'{path}: no robot {unknown[0]!r} in the cell ({", ".join(names)})')
    goals = []
    for name in names:
        g = doc.get(name)
        if g is None:
            goals.append(None)
            continue
        if (not isinstance(g, (list, tuple)) or len(g) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           and math.isfinite(v) for v in g)):
            raise ValueError(f'{path}: {name}: a goal is [x_m, y_m] (two finite numbers), '
                             f'got {g!r}')
        goals.append((float(g[0]), float(g[1])))
    return goals


def run_goals(args) -> dict[str, Any]:
    """Run the cell of ``args.config`` to the goals of ``args.goals``; the summary."""
    from bd_ros import config
    from bd_ros.core.loops.cell_controller import planner_from_values
    from bd_ros.core.loops.ensemble_loop import ScheduleLoop
    check_file_run(args, '--goals', 'a cell with a cell_controller_node section',
                   _NOT_WITH_GOALS, 'the file gives the robots, the planner the forcing')
    dyn = config.load_params_file(args.config, 'dynamics_node')
    if not dyn['robots']:
        raise ValueError(f'{args.config}: --goals steers a cell: the file names no robots')
    ctl = config.load_params_file(args.config, 'cell_controller_node')
    if list(ctl['robots']) != list(dyn['robots']):
        raise ValueError(f'{args.config}: the cell_controller_node section must name the '
                         f'dynamics node\'s robots in order ({", ".join(dyn["robots"])})')
    if args.temperature is not None:
        dyn['temperature_k'] = args.temperature
    if args.seed is not None:
        dyn['noise_seed'] = args.seed
    names = list(dyn['robots'])
    goals = load_goals_file(args.goals, names)
    t_max = DEFAULT_T_MAX_S if args.duration is None else float(args.duration)
    if not t_max > 0:
        raise ValueError(f'--duration must be > 0 s, got {args.duration!r}')
    loop = ScheduleLoop(dyn, planner_from_values(ctl), ctl['schedule_horizon_s'],
                        1.0 / ctl['control_rate_hz'])
    log = None
    if getattr(args, 'log', None):
        from bd_ros.cli.goals_log import GoalsLog
        log = GoalsLog(args.log, names, goals, dyn, ctl, {
            'config': args.config, 'goals_file': args.goals, 'duration_s': t_max,
            'goals': {n: list(g) if g else None for n, g in zip(names, goals)}})
        log.attach(loop)
    wall0 = time.perf_counter()
    try:
        result = loop.run(goals, t_max)
    finally:
        if log is not None:
            log.close()
    wall = time.perf_counter() - wall0
    tol = ctl['goal_tolerance_m']
    robots = []
    for i, name in enumerate(names):
        g = goals[i]
        entry = {'name': name, 'goal': list(g) if g else None,
                 'final': dict(zip(('x', 'y', 'heading'), map(float, result.poses[i])))}
        if g is not None:
            d = [math.hypot(p[i, 0] - g[0], p[i, 1] - g[1]) for p in result.history]
            first = next((t for t, di in zip(result.times_s, d) if di <= tol), None)
            entry.update(distance=d[-1], reached=d[-1] <= tol, first_within_s=first)
        robots.append(entry)
    walls = np.array(result.planning_wall_s)
    return {
        'mode': 'goals', 'config': args.config, 'goals_file': args.goals,
        'units': {'length': 'm', 'time': 's'}, 'tolerance': tol,
        'status': result.status['mode'], 'reached': result.reached,
        'time_to_goals': result.time_s if result.reached else None,
        'simulated_time': result.time_s, 'updates': result.updates,
        'closest_approach': result.closest_approach_m,
        'planning_wall_s': {'mean': float(walls.mean()), 'p95': float(np.percentile(walls, 95)),
                            'max': float(walls.max()), 'total': float(walls.sum())},
        'wall_s': wall, 'robots': robots,
        'feasible': result.status.get('feasible'), 'reason': result.status.get('reason', ''),
        'log': None if log is None else log.path,
    }


def text_goals(doc: dict[str, Any]) -> str:
    """The summary as lines for a reader (um, s)."""
    p = doc['planning_wall_s']
    head = (f'{doc["status"]} after {doc["simulated_time"]:.0f} simulated s ({doc["updates"]} '
            f'updates; planning {p["total"]:.2f} s in all, mean {p["mean"] * 1e3:.0f} ms, p95 '
            f'{p["p95"] * 1e3:.0f} ms, max {p["max"] * 1e3:.0f} ms); closest approach of two '
            f'robots {doc["closest_approach"] * 1e6:.1f} um')
    lines = [head, f'{"robot":>10} {"goal [um]":>20} {"distance [um]":>14} {"reached":>8} '
                   f'{"first within [s]":>17}']
    for r in doc['robots']:
        if r['goal'] is None:
            lines.append(f'{r["name"]:>10} {"(none: held)":>20}')
            continue
        g = f'({r["goal"][0] * 1e6:.1f}, {r["goal"][1] * 1e6:.1f})'
        first = '-' if r['first_within_s'] is None else f'{r["first_within_s"]:.0f}'
        lines.append(f'{r["name"]:>10} {g:>20} {r["distance"] * 1e6:14.2f} '
                     f'{"yes" if r["reached"] else "no":>8} {first:>17}')
    if doc['reason']:
        lines.append(f'infeasible: {doc["reason"]}')
    return '\n'.join(lines)


def dumps(doc: dict[str, Any]) -> str:
    return json.dumps(json_safe(doc), indent=2, allow_nan=False)
