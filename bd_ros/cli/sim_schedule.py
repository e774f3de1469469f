"""``bd-sim --config F --schedule S``: a forcing schedule offline, executed as the node does.

The schedule file is the ``forcing_schedule`` message in YAML::

    joint_names: [a, b, stiffness]          # any order; a rod robot: rod_amplitude
    points:                                 # piecewise constant: each holds until the next
      - {time_from_start: 0.0, positions: [300.0, 20.0, 1.0e-5]}
      - {time_from_start: 12.5, positions: [-300.0, 40.0, 2.0e-5]}
      - {time_from_start: 30.0, positions: [-300.0, 40.0, 2.0e-5]}   # the end

(``time_from_start`` in seconds, rounded to whole nanoseconds). The robot or cell of the config
starts from its initial pose and forcing, the schedule starts at once, and the core's
:class:`~bd_ros.core.world.ticker.DynamicsTicker` (the dynamics node's tick) makes every switch and
the end (``schedule_end`` of the config: zero or hold) exactly; ``--duration`` runs on past the
end (default: stop there). The summary gives the pose of every robot at each switch and at the
end, in SI units: what the dynamics node publishes given the same schedule, at any tick rate.
"""
from __future__ import annotations

import json
import math
from typing import Any

from bd_ros.cli.common import override_values
from bd_ros.cli.sim_case import check_file_run
from bd_ros.common import json_safe

__all__ = ['load_schedule_file', 'run_schedule', 'text_schedule', 'dumps']

_NS = 1_000_000_000
#: Node-clock time the offline run starts at (a tick needs a positive clock).
_T0_NS = _NS
#: Flags a schedule run takes: the parameter each overrides (the forcing is the schedule's).
_FLAGS = {'model': 'model', 'temperature': 'temperature_k', 'seed': 'noise_seed'}
#: Flags that a schedule run cannot honour (the schedule gives the forcing).
_NOT_WITH_A_SCHEDULE = ('a', 'b', 'stiffness', 'rod_amplitude', 'forcing_file', 'forcing_from',
                        'eps', 'delta', 'alpha', 'R1', 'R2', 'k', 'runs')


def load_schedule_file(path: str) -> tuple[list[str], list[tuple[int, list[float]]]]:
    """``(joint_names, [(time_from_start_ns, positions), ...])`` from a schedule YAML file;
    ``ValueError`` (one line, naming the file) for a bad one."""
    from bd_ros.config import read_yaml
    doc = read_yaml(path)
    if not isinstance(doc, dict) or not isinstance(doc.get('points'), list):
        raise ValueError(f'{path}: a schedule file has joint_names and a list of points')
    names = doc.get('joint_names', ['a', 'b', 'stiffness'])
    points = []
    for k, p in enumerate(doc['points']):
        if not isinstance(p, dict) or 'time_from_start' not in p or 'positions' not in p:
            raise ValueError(f'{path}: point {k} needs time_from_start [s] and positions')
        t = p['time_from_start']
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise ValueError(f'{path}: point {k}: time_from_start must be a number of seconds')
        points.append((int(round(t * _NS)), list(p['positions'])))
    return list(names), points


def run_schedule(args) -> dict[str, Any]:
    """Run ``args.schedule`` on the robot or cell of ``args.config``; the JSON-ready summary."""
    from bd_ros import config
    from bd_ros.core.world.limits import InputError
    from bd_ros.core.world.ticker import DynamicsTicker
    check_file_run(args, '--schedule', 'the robot or cell it drives', _NOT_WITH_A_SCHEDULE,
                   'the schedule gives the forcing', 'SI units, one model')
    values = config.load_params_file(args.config, 'dynamics_node')
    override_values(values, args, _FLAGS)
    names, points = load_schedule_file(args.schedule)
    try:
        ticker = DynamicsTicker(values)
        ticker.tick(_T0_NS)
        schedule = ticker.schedule_from_points(0, names, points)
        ticker.command_schedule(schedule, _T0_NS)
    except (InputError, ValueError) as exc:
        raise ValueError(f'{args.schedule}: {exc}') from None
    extra = 0.0 if args.duration is None else float(args.duration)
    if not extra >= 0:
        raise ValueError(f'--duration must be >= 0 s past the end, got {args.duration!r}')
    stops = [_T0_NS + t for t in schedule.offsets_ns]
    if extra > 0:
        stops.append(stops[-1] + int(round(extra * _NS)))
    samples = []
    for t in stops:
        ticker.tick(t)
        poses = ticker.sim.poses if ticker.is_cell else [ticker.sim.pose]
        samples.append({'t': (t - _T0_NS) / _NS, 'forcing': list(ticker.sim.forcing_command),
                        'poses': [dict(zip(('x', 'y', 'heading'), map(float, p)))
                                  for p in poses]})
    robot_names = list(ticker.sim.names) if ticker.is_cell else ['robot']
    return {'mode': 'schedule', 'config': args.config, 'schedule': args.schedule,
            'model': ticker.sim.model, 'schedule_end': values['schedule_end'],
            'units': {'length': 'm', 'time': 's', 'angle': 'rad', 'acceleration': 'm/s^2'},
            'robots': robot_names, 'samples': samples,
            'final': dict(zip(robot_names, samples[-1]['poses']))}


def text_schedule(doc: dict[str, Any]) -> str:
    """The summary as lines for a reader (um, degrees)."""
    lines = [f'forcing schedule {doc["schedule"]} on {doc["config"]} ({doc["model"]} model, '
             f'{len(doc["samples"])} stops, at the end: {doc["schedule_end"]})',
             f'{"t [s]":>10} {"a":>9} {"b":>9} {"third":>10}  robot: x, y [um], heading [deg]']
    for s in doc['samples']:
        a, b, third = s['forcing']
        where = '; '.join(f'{n}: {p["x"] * 1e6:.4f}, {p["y"] * 1e6:.4f}, '
                          f'{math.degrees(p["heading"]):.3f}'
                          for n, p in zip(doc['robots'], s['poses']))
        lines.append(f'{s["t"]:10.4f} {a:9.4g} {b:9.4g} {third:10.4g}  {where}')
    return '\n'.join(lines)


def dumps(doc: dict[str, Any]) -> str:
    return json.dumps(json_safe(doc), indent=2, allow_nan=False)
