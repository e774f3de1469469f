"""A world built from a parameter set with the dynamics node's parameter names.

A parameter set is a mapping with the names of ``bd_ros.config.DYNAMICS_PARAMS``; the robot's
names are those of :class:`~bd_ros.core.model.params.RobotParams`. From it come the robot (or,
with a non-empty ``robots`` list, the robots of a fluid cell, each built from the nested
parameters ``NAME.field``: see :func:`cell_robots_from_values`), the forcing and pose it
starts and resets with, the thermal noise, the simulated tracker and the simulator itself
(:func:`make_simulator`). The parameter groups say what a change of one rebuilds.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..model.noise import NoiseSettings
from ..model.params import RobotParams
from .cell import Cell, CellRobot
from .limits import is_cell
from .simulator import Simulator
from .tracker import TrackerSettings

__all__ = ['ROBOT_FIELDS', 'NOISE_FIELDS', 'TRACKER_FIELDS', 'is_cell', 'third_name',
           'initial_forcing', 'initial_pose', 'robot_from_values', 'cell_robots_from_values',
           'noise_from_values', 'tracker_from_values', 'make_simulator']

#: Parameters that describe the physical robot or the model: changing one rebuilds the
#: simulator (keeping the pose and the forcing command).
ROBOT_FIELDS = frozenset({'radius1_m', 'radius2_m', 'rest_length_m', 'viscosity_pa_s',
                          'omega_rad_s', 'excess_mass_kg', 'model'})
#: Parameters of the thermal noise and the background flow (applied without a rebuild).
NOISE_FIELDS = frozenset({'temperature_k', 'noise_seed', 'noise_step_s',
                          'background_velocity_m_s'})
#: Parameters of the simulated tracker (changing one restarts it).
TRACKER_FIELDS = frozenset({'tracking_rate_hz', 'tracking_position_noise_m',
                            'tracking_heading_noise_rad', 'tracking_latency_s',
                            'tracking_dropout'})


def third_name(values: Mapping[str, Any]) -> str:
    """The parameter holding the forcing's third value: ``stiffness_n_m`` or, for the rod
    robot (not in a cell, whose third value is always the stiffness), ``rod_amplitude_m``."""
    if values['robot_type'] == 'rod' and not is_cell(values):
        return 'rod_amplitude_m'
    return 'stiffness_n_m'


def initial_forcing(values: Mapping[str, Any]) -> tuple[float, float, float]:
    """The forcing ``(a, b, third)`` the parameters start (and reset) with."""
    return (values['forcing_a_m_s2'], values['forcing_b_m_s2'], values[third_name(values)])


def initial_pose(values: Mapping[str, Any]) -> tuple[float, float, float]:
    """The pose ``(x_m, y_m, heading_rad)`` the parameters start (and reset) with."""
    return values['initial_x_m'], values['initial_y_m'], values['initial_heading_rad']


#: The parameters that make up the physical robot, named as :class:`RobotParams`' fields.
_ROBOT_NAMES = ('robot_type', 'radius1_m', 'radius2_m', 'rest_length_m', 'viscosity_pa_s',
                'omega_rad_s', 'excess_mass_kg', 'stiffness_n_m', 'rod_amplitude_m')


def robot_from_values(values: Mapping[str, Any]) -> RobotParams:
    """The core's robot from a parameter set (``ValueError`` naming a broken rule)."""
    return RobotParams(**{name: values[name] for name in _ROBOT_NAMES})


#: The nested parameters of a cell's robot that build its RobotParams (the fluid is the cell's).
_CELL_BUILD_NAMES = ('robot_type', 'radius1_m', 'radius2_m', 'rest_length_m', 'excess_mass_kg',
                     'rod_amplitude_m')


def cell_robots_from_values(values: Mapping[str, Any]) -> list[CellRobot]:
    """The robots of a cell: for each name in ``values['robots']``, the nested parameters
    ``NAME.field`` (``NAME.stiffness_scale``, ``NAME.initial_x_m``, ... and the build), each
    defaulting to the top-level ``field`` (``stiffness_scale``: 1). ``ValueError`` naming the
    robot and the broken rule."""
    out = []
    for name in values['robots']:
        def get(field, default=None):
            return values.get(f'{name}.{field}', values.get(field, default))
        try:
            build = RobotParams(**{f: (get(f) if f in _CELL_BUILD_NAMES else values[f])
                                   for f in _ROBOT_NAMES})
            # A controller's model of a robot has no start pose: (0, 0, 0) then.
            out.append(CellRobot(name, build, get('stiffness_scale', 1.0),
                                 (get('initial_x_m', 0.0), get('initial_y_m', 0.0),
                                  get('initial_heading_rad', 0.0))))
        except ValueError as exc:
            text = str(exc)     # CellRobot's own messages name the robot already
            raise ValueError(text if text.startswith(f'robot {name}: ')
                             else f'robot {name}: {text}') from None
    return out


def noise_from_values(values: Mapping[str, Any]) -> NoiseSettings:
    """The thermal noise and background flow a parameter set configures (defaults: none)."""
    return NoiseSettings(values.get('temperature_k', 0.0), values.get('noise_seed', 0),
                         values.get('noise_step_s', NoiseSettings.step_s),
                         tuple(values.get('background_velocity_m_s', (0.0, 0.0))))


def tracker_from_values(values: Mapping[str, Any]) -> TrackerSettings:
    """The simulated tracker a parameter set configures (default: off)."""
    return TrackerSettings(values.get('tracking_rate_hz', 0.0),
                           values.get('tracking_position_noise_m', 0.0),
                           values.get('tracking_heading_noise_rad', 0.0),
                           values.get('tracking_latency_s', 0.0),
                           values.get('tracking_dropout', 0.0))


def make_simulator(values: Mapping[str, Any], forcing=None, pose=None) -> Simulator | Cell:
    """The core's simulator for a parameter set, at its initial forcing and pose unless given
    (``ValueError`` naming a broken rule): a :class:`~bd_ros.core.world.cell.Cell` if the set has
    ``robots``, else a :class:`~bd_ros.core.world.simulator.Simulator` (a cell of one).
    ``pose``: shape ``(n, 3)``, one row per robot (the single robot: one row, or the triple
    ``(x_m, y_m, heading_rad)``); either starts from the set's initial pose(s) and is placed
    there."""
    forcing = initial_forcing(values) if forcing is None else forcing
    if is_cell(values):
        sim = Cell(cell_robots_from_values(values), values['model'], forcing,
                   noise=noise_from_values(values))
    else:
        sim = Simulator(robot_from_values(values), values['model'], forcing=forcing,
                        pose=initial_pose(values), noise=noise_from_values(values))
    if pose is not None:
        poses = np.asarray(pose, dtype=float)
        sim.set_poses(poses[None] if poses.shape == (3,) and not is_cell(values) else poses)
    return sim
