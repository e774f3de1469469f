"""Reference policies for the environments: the package's ensemble planner, and a random one.

:class:`PlannerPolicy` is the cell controller's :class:`~bd_ros.core.control.ensemble.EnsemblePlanner`
acting through an environment's observations and scaled actions: given the same robots, goals
and control period it commands what the planner commands in an in-process loop on a
:class:`~bd_ros.core.world.cell.Cell`, and so reaches the goals the same way.
"""
from __future__ import annotations


import numpy as np

from bd_ros.core.control.ensemble import EnsemblePlanner
from bd_ros.core.control.ensemble_response import ModelRobot
from bd_ros.core.control.steering import SteeringBounds
from bd_ros.core.world.build import cell_robots_from_values

from .scenario import Scenario

__all__ = ['make_reference_planner', 'PlannerPolicy', 'RandomPolicy']


def make_reference_planner(scenario: Scenario) -> EnsemblePlanner:
    """The planner for a scenario: its model of each robot is the YAML's
    ``cell_controller_node`` builds (the true builds when that section names no robots), its
    bounds, goal tolerance and control period the environment's, its replan interval and seed
    the section's (or their declared defaults), its planning budget (work, not wall time:
    its plans do not depend on the machine) the section's ``planning_candidates``."""
    ctl = scenario.controller
    robots = cell_robots_from_values(ctl) if ctl.get('robots') else scenario.robots
    if len(robots) != scenario.n:
        raise ValueError(f'config: the cell_controller_node section has {len(robots)} robots, '
                         f'the dynamics node {scenario.n}')
    model = [ModelRobot(r.build, r.stiffness_scale) for r in robots]
    bounds = SteeringBounds(max_amplitude_m_s2=scenario.max_amplitude_m_s2,
                            min_stiffness_n_m=scenario.min_stiffness_n_m,
                            max_stiffness_n_m=scenario.max_stiffness_n_m)
    return EnsemblePlanner(model, bounds, goal_tolerance_m=scenario.goal_tolerance_m,
                           full_replan_interval_s=ctl.get('full_replan_interval_s', 10.0),
                           control_period_s=scenario.control_period_s,
                           planning_candidates=ctl.get('planning_candidates',
                                                       EnsemblePlanner.ALL_CANDIDATES),
                           seed=ctl.get('planner_seed', 0),
                           names=[r.name for r in robots])


class PlannerPolicy:
    """The ensemble planner as a policy: observation in, scaled action out.

    Parameters
    ----------
    env : CellEnv or RobotEnv (point goals), possibly wrapped
        The environment whose scaling it inverts.

    Call :meth:`reset` at the start of every episode (the planner's plan and clock start
    again); each call then advances the planner's clock by one control period. The last
    command's status (:meth:`EnsemblePlanner.update`) is :attr:`status`.
    """

    def __init__(self, env):
        self.scenario: Scenario = env.unwrapped.scenario
        if getattr(env.unwrapped, 'goal', 'point') != 'point':
            raise ValueError('env: the planner steers to goal points, not courses')
        self.reset()

    def reset(self) -> None:
        self.planner = make_reference_planner(self.scenario)
        self.t_s = 0.0
        self.status: dict | None = None

    def __call__(self, observation) -> np.ndarray:
        poses, goals = self.scenario.poses_from_observation(observation)
        cmd = self.planner.update(self.t_s, poses, [tuple(g) for g in goals])
        self.status = cmd.status
        self.t_s += self.scenario.control_period_s
        return self.scenario.action(cmd.forcing)


class RandomPolicy:
    """Uniform random actions from the environment's action space (seeded)."""

    def __init__(self, env, seed: int | None = None):
        self.space = env.action_space
        self.space.seed(seed)

    def __call__(self, observation) -> np.ndarray:
        return self.space.sample()
