"""The cell controller without ROS: the planner its parameters describe, the schedule it sends.

What ``cell_controller_node`` does with each planner update, shared with the in-process loop of
:mod:`.ensemble_loop` (so that both send the same schedules): :func:`planner_from_values` builds
the :class:`~bd_ros.core.control.ensemble.EnsemblePlanner` of a parameter set, and
:func:`next_schedule` turns an update into the forcing schedule to send.
"""
from __future__ import annotations

from typing import Any, Mapping

from ..control.ensemble import EnsemblePlanner
from ..control.ensemble_response import ModelRobot
from ..control.steering import SteeringBounds
from ..world.schedule import ForcingSchedule
from ..world.build import cell_robots_from_values

__all__ = ['planner_from_values', 'next_schedule', 'DONE_MODES', 'HOLD_HORIZONS']

#: Planner modes in which the loop stops commanding: every goal reached, or the best effort.
DONE_MODES = ('reached', 'best_effort', 'idle')
#: Horizons that zero forcing is held for once the goals are reached (or the best effort):
#: a controller at rest sends a schedule a tenth as often.
HOLD_HORIZONS = 10


def planner_from_values(values: Mapping[str, Any]) -> EnsemblePlanner:
    """The planner a cell controller's parameter set describes: top-level and nested
    (``NAME.field``) values in one mapping, a missing nested value taking the top-level one.
    ``ValueError`` naming the broken rule (and the robot)."""
    if not values['robots']:
        raise ValueError('robots: name the robots of the cell (in the dynamics node\'s order)')
    model = []
    for robot in cell_robots_from_values(values):
        try:
            model.append(ModelRobot(robot.build, robot.stiffness_scale))
        except ValueError as exc:
            raise ValueError(f'robot {robot.name}: {exc}') from None
    bounds = SteeringBounds(max_amplitude_m_s2=values['max_amplitude_m_s2'],
                            min_stiffness_n_m=values['min_stiffness_n_m'],
                            max_stiffness_n_m=values['max_stiffness_n_m'])
    if bounds.min_stiffness_n_m > bounds.max_stiffness_n_m:
        raise ValueError('min_stiffness_n_m must not exceed max_stiffness_n_m')
    return EnsemblePlanner(model, bounds, goal_tolerance_m=values['goal_tolerance_m'],
                           full_replan_interval_s=values['full_replan_interval_s'],
                           control_period_s=1.0 / values['control_rate_hz'],
                           planning_candidates=values['planning_candidates'],
                           seed=values['planner_seed'], names=values['robots'])


def next_schedule(planner: EnsemblePlanner, command, horizon_s: float,
                  retry_s: float) -> ForcingSchedule:
    """The schedule a controller sends after ``command`` (one :meth:`EnsemblePlanner.update`):
    the plan's next ``horizon_s`` seconds while planning; zero forcing for ``retry_s`` when
    no plan was found this update (``waiting``: the next update tries afresh), and for
    :data:`HOLD_HORIZONS` horizons otherwise (the robots hold still until the next update)."""
    mode = command.status['mode']
    if mode == 'waiting':
        return ForcingSchedule.from_segments([(retry_s, command.forcing)])
    if mode != 'planning':
        # Zero forcing cannot run away: held HOLD_HORIZONS horizons before the next look (a
        # robot pushed off its goal by noise or a flow is re-planned for then).
        return ForcingSchedule.from_segments([(HOLD_HORIZONS * horizon_s, command.forcing)])
    return ForcingSchedule.from_segments(planner.schedule(command, horizon_s))
