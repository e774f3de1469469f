"""``bd-sim --config CELL.yaml``: a fluid cell offline, one summary per robot.

A configuration with ``robots`` (the dynamics node's cell) is run by the core's
:class:`~bd_ros.core.world.cell.Cell`, built exactly as the node builds it
(:func:`bd_ros.core.world.build.make_simulator`), under the initial forcing ``(a, b, stiffness)`` of
the file (or ``--a``, ``--b``, ``--stiffness``) for ``--duration`` seconds. The output gives, per
robot, its build, the averaged model's prediction for it (regime, rectilinear states), and where
the run took it; and the pairs closer than their rest length at the end (where the dilute-cell
model does not hold).
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict
from typing import Any

from bd_ros.cli.common import override_values, reject_flags
from bd_ros.common import json_safe

__all__ = ['is_cell_config', 'run_cell', 'text_cell', 'CELL_FLAGS']

#: Flags that describe one robot (not a cell) or another kind of run.
_NOT_FOR_A_CELL = ('robot', 'x', 'y', 'heading', 'rod_amplitude', 'forcing_file', 'eps',
                   'delta', 'alpha', 'R1', 'R2', 'k')
#: Flags a cell run takes: parameter name each overrides.
CELL_FLAGS = {'model': 'model', 'a': 'forcing_a_m_s2', 'b': 'forcing_b_m_s2',
              'stiffness': 'stiffness_n_m'}


def is_cell_config(path: str) -> bool:
    """True if the parameter file describes a cell (``robots`` not empty); ``ValueError`` (one
    line) for a bad file."""
    from bd_ros import config
    return bool(config.load_params_file(path, 'dynamics_node')['robots'])


def _values(args) -> dict[str, Any]:
    from bd_ros import config
    reject_flags(args, _NOT_FOR_A_CELL, f'{{flag}} describes one robot: a cell ({args.config}) '
                 f'gives each robot its own in the file')
    reject_flags(args, ('compare', 'dimensionless'),
                 f'{{flag}} cannot be combined with a cell ({args.config})')
    values = config.load_params_file(args.config, 'dynamics_node')
    override_values(values, args, CELL_FLAGS)
    return values


def _state(s, velocity_scale: float, time_scale: float) -> dict[str, Any]:
    si = s.in_si(velocity_scale, time_scale)
    return {'heading': si.heading_rad, 'stable': bool(si.stable),
            'velocity': list(si.velocity_m_s), 'course': si.course_rad,
            'speed': si.speed_m_s, 'time_constant': si.time_constant_s}


def run_cell(args, duration_s: float) -> dict[str, Any]:
    """Run the cell of ``args.config`` for ``duration_s`` simulated seconds; the JSON-ready
    summary (SI units)."""
    from bd_ros.core.world.build import make_simulator
    if not duration_s > 0:
        raise ValueError(f'--duration must be > 0 s, got {duration_s!r}')
    values = _values(args)
    try:
        cell = make_simulator(values)
    except ValueError as exc:
        raise ValueError(f'{args.config}: {exc}') from None
    start = cell.poses
    turned0 = cell.continuous_headings
    predictions = cell.predictions()
    cell.advance(duration_s)
    end = cell.poses
    turned = cell.continuous_headings - turned0
    robots = []
    for i, (robot, pr) in enumerate(zip(cell.robots, predictions)):
        v = (end[i, :2] - start[i, :2]) / duration_s
        robots.append({
            'name': robot.name, 'robot_type': robot.build.robot_type,
            'build': asdict(robot.build), 'stiffness_scale': robot.stiffness_scale,
            'stiffness': float(cell.spring_stiffness_n_m[i]),
            'initial': dict(zip(('x', 'y', 'heading'), map(float, start[i]))),
            'final': dict(zip(('x', 'y', 'heading'), map(float, end[i]))),
            'mean_velocity': [float(v[0]), float(v[1])], 'mean_speed': math.hypot(*v),
            'mean_rotation_rate': float(turned[i] / duration_s),
            'regime': pr.regime,
            'rectilinear_states': [_state(s, cell.velocity_scale_m_s[i], 1 / cell.omega_rad_s)
                                   for s in pr.states],
            'validity_problems': list(pr.validity_problems),
        })
    a, b, k = cell.forcing_command
    return {
        'mode': 'cell', 'config': args.config, 'model': cell.model,
        'units': {'length': 'm', 'time': 's', 'angle': 'rad', 'velocity': 'm/s',
                  'rotation_rate': 'rad/s', 'acceleration': 'm/s^2', 'stiffness': 'N/m'},
        'fluid': {'viscosity_pa_s': values['viscosity_pa_s'],
                  'omega_rad_s': values['omega_rad_s']},
        'forcing': {'a': a, 'b': b, 'stiffness': k}, 'duration': duration_s,
        'robots': robots,
        'close_pairs_at_end': [{'robots': [cell.names[i], cell.names[j]], 'distance': d}
                               for i, j, d in cell.close_pairs()],
    }


def text_cell(doc: dict[str, Any]) -> str:
    """The summary as lines for a reader (um, um/s, degrees)."""
    f = doc['forcing']
    lines = [f'cell of {len(doc["robots"])} robots ({doc["model"]} model), forcing a = '
             f'{f["a"]:g} m/s^2, b = {f["b"]:g} m/s^2, stiffness {f["stiffness"]:g} N/m, '
             f'{doc["duration"]:g} s',
             f'{"robot":>10} {"type":>6} {"regime":>9} {"stable heading":>15} '
             f'{"pred. speed":>12} {"travelled":>11} {"mean speed":>11} {"final heading":>14}']
    for r in doc['robots']:
        # The stable state the robot is nearest at the end (they come in opposite pairs).
        stable = sorted((s for s in r['rectilinear_states'] if s['stable']),
                        key=lambda s: abs(math.remainder(s['heading'] - r['final']['heading'],
                                                         2 * math.pi)))
        head = f'{math.degrees(stable[0]["heading"]):11.2f} deg' if stable else f'{"-":>15}'
        speed = f'{stable[0]["speed"] * 1e6:8.4g} um/s' if stable else f'{"-":>12}'
        dist = math.hypot(r['final']['x'] - r['initial']['x'],
                          r['final']['y'] - r['initial']['y'])
        lines.append(f'{r["name"]:>10} {r["robot_type"]:>6} {r["regime"]:>9} {head} {speed} '
                     f'{dist * 1e6:8.4g} um {r["mean_speed"] * 1e6:6.4g} um/s '
                     f'{math.degrees(r["final"]["heading"]):10.2f} deg')
        for p in r['validity_problems']:
            lines.append(f'{"":>10} outside the model\'s validity: {p}')
    for p in doc['close_pairs_at_end']:
        lines.append(f'warning: {p["robots"][0]} and {p["robots"][1]} end {p["distance"]:.3g} m '
                     f'apart, closer than their rest length (no interaction is modelled)')
    return '\n'.join(lines)


def dumps(doc: dict[str, Any]) -> str:
    return json.dumps(json_safe(doc), indent=2, allow_nan=False)
