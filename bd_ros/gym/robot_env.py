"""``bd_ros/Robot-v0``: one robot steered to a goal point or onto a course.

One robot is a cell of one: the environment is :class:`~bd_ros.gym.cell_env.CellEnv` with a
one-robot YAML (default: the shipped ``config/bd_ros.yaml``) and the heading controller's
bounds and tolerances, plus the course goal.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from bd_ros.core.model.angles import angle_difference
from bd_ros.core.model.params import finite_number

from .cell_env import CellEnv

__all__ = ['RobotEnv', 'GOAL_KINDS']

#: What a Robot-v0 episode asks for.
GOAL_KINDS = ('point', 'course')


class RobotEnv(CellEnv):
    """One robot of a one-robot YAML, to a goal point or a course.

    Parameters
    ----------
    config : str, optional
        A one-robot ``--params-file`` YAML (default: the shipped ``config/bd_ros.yaml``).
    goal : {'point', 'course'}
        ``'point'``: as :class:`CellEnv` with one robot. ``'course'``: travel along a course
        (the random one of each episode, or ``course_rad``).
    course_rad : float, optional
        A fixed course for every episode (``reset(options={'course_rad': ...})``: for one).
    course_tolerance_rad : float, optional
        A course is reached when the direction of the step's displacement is within this of
        it; default: the YAML's ``heading_controller_node`` ``course_tolerance_rad``.
    **kwargs
        As :class:`CellEnv`; bounds and ``goal_tolerance_m`` default to the YAML's
        ``heading_controller_node`` section (its declared defaults without one).

    Notes
    -----
    Spaces, scaling and seeding as :class:`CellEnv` (shape ``(1, 6)``). For a course goal the
    observation's last two columns are ``cos, sin`` of the course; the **reward** of a step is
    the displacement along the course in units of ``D``, and the episode **terminates** when
    the step's displacement (non-zero) points within ``course_tolerance_rad`` of the course.
    """

    CONTROLLER_NODE = 'heading_controller_node'
    DEFAULT_CONFIG = 'bd_ros.yaml'

    def __init__(self, config: str | None = None, goal: str = 'point',
                 course_rad: float | None = None, course_tolerance_rad: float | None = None,
                 **kwargs):
        if goal not in GOAL_KINDS:
            raise ValueError(f"goal must be one of {', '.join(GOAL_KINDS)}, got {goal!r}")
        super().__init__(config, **kwargs)
        self.goal = goal
        self._fixed_course = None if course_rad is None else finite_number('course_rad',
                                                                           course_rad)
        tol = (self.scenario.controller['course_tolerance_rad'] if course_tolerance_rad is None
               else finite_number('course_tolerance_rad', course_tolerance_rad))
        if not 0 < tol <= math.pi:
            raise ValueError(f'course_tolerance_rad must be in (0, pi], got {tol!r}')
        self.course_tolerance_rad = tol
        if goal == 'course':
            self.observation_space.low[:, 4:6] = -1.0
            self.observation_space.high[:, 4:6] = 1.0
        self.course_rad = math.nan

    @staticmethod
    def _one_robot() -> bool:
        return True

    def _set_course(self, course: float, options: dict[str, Any]) -> None:
        if 'course_rad' in options:
            course = finite_number("options['course_rad']", options['course_rad'])
        elif self._fixed_course is not None:
            course = self._fixed_course
        self.course_rad = float(course) if self.goal == 'course' else math.nan

    def _goal_columns(self):
        if self.goal == 'point':
            return self.goals_m
        return ('course', np.array([[math.cos(self.course_rad), math.sin(self.course_rad)]]))

    def _evaluate(self, before: np.ndarray, after: np.ndarray) -> tuple[float, bool]:
        if self.goal == 'point':
            return super()._evaluate(before, after)
        dx, dy = after[0, :2] - before[0, :2]
        along = dx * math.cos(self.course_rad) + dy * math.sin(self.course_rad)
        on_course = (math.hypot(dx, dy) > 0 and abs(angle_difference(
            math.atan2(dy, dx), self.course_rad)) <= self.course_tolerance_rad)
        return along / self.scenario.distance_scale_m, on_course

    def _info(self) -> dict[str, Any]:
        info = super()._info()
        if self.goal == 'course':
            info['course_rad'] = self.course_rad
        return info

    def _render_goal(self) -> dict[str, Any]:
        if self.goal == 'point':
            return super()._render_goal()
        return {'course_rad': self.course_rad}
