"""``bd_ros/Cell-v0``: N robots of one fluid cell steered by one shared forcing to their goals.

The robots, their thermal noise and the tracker are those of a dynamics node's YAML; the
simulation is the node's own tick (:class:`~bd_ros.core.world.ticker.DynamicsTicker` driving a
:class:`~bd_ros.core.world.cell.Cell`), one tick per action, so that an episode is what the node
would simulate for the same commands.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from bd_ros.core.world.ticker import DynamicsTicker

from .render import draw_scene
from .scenario import Scenario, find_config

__all__ = ['CellEnv', 'observation_space', 'action_space']


def action_space() -> spaces.Box:
    """``(a, b, stiffness)`` scaled to ``[-1, 1]`` (see :class:`CellEnv`)."""
    return spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float64)


def observation_space(n: int) -> spaces.Box:
    """Shape ``(n, 6)``: scaled positions and goals unbounded, cosines and sines in
    ``[-1, 1]`` (see :mod:`bd_ros.gym.scenario`)."""
    low = np.full((n, 6), -np.inf)
    high = np.full((n, 6), np.inf)
    low[:, 2:4], high[:, 2:4] = -1.0, 1.0
    return spaces.Box(low, high, dtype=np.float64)


class CellEnv(gym.Env):
    """N robots in one oscillating fluid, one forcing ``(a, b, stiffness)`` for all.

    Parameters
    ----------
    config : str, optional
        A ``--params-file`` YAML (the nodes' format); the robots are its ``dynamics_node``
        section's (default: the shipped ``config/cell_steering.yaml``, three robots).
    render_mode : {None, 'rgb_array'}
    control_period_s : float
        Simulated time each action is held [s].
    max_steps : int
        Steps after which an episode is truncated.
    goal_distance_m : float
        Random goals lie ``U(0.5, 1)`` times this from each robot's start.
    goal_tolerance_m : float, optional
        A robot is at its goal within this; default: the YAML's ``cell_controller_node``
        ``goal_tolerance_m`` (its declared default without that section).
    distance_scale_m : float
        ``D`` of the observation and the reward.
    max_amplitude_m_s2, min_stiffness_n_m, max_stiffness_n_m : float, optional
        Bounds of the action; defaults: the YAML's ``cell_controller_node`` ones. They must lie
        within the dynamics node's limits.
    stiffness_mapping : {'log', 'linear'}
        How the action's third component maps onto ``[min_stiffness_n_m, max_stiffness_n_m]``.
    goals : array_like, shape (n, 2), optional
        Fixed goal points [m] for every episode instead of random ones (``reset(options=
        {'goals': ...})`` sets them for one episode).

    Notes
    -----
    **Action** ``u`` in ``[-1, 1]^3`` (clipped): ``a = A u0``, ``b = A u1`` with ``A =
    max_amplitude_m_s2``; stiffness ``exp(log s_lo + (u2 + 1)/2 (log s_hi - log s_lo))``
    (``'log'``; a zero ``s_lo`` is ``1e-3 s_hi``) or ``s_lo + (u2 + 1)/2 (s_hi - s_lo)``
    (``'linear'``), ``s_lo, s_hi = min_stiffness_n_m, max_stiffness_n_m``. Robot ``i``'s spring
    gets its ``stiffness_scale`` times the commanded stiffness.

    **Observation**, shape ``(n, 6)``, float64: per robot ``x/D, y/D, cos h, sin h, gx/D,
    gy/D`` (odom frame, ``D = distance_scale_m``). With the YAML's tracker on
    (``tracking_rate_hz > 0``), the pose columns are the last measurement that has arrived
    (noise, latency and dropout as configured; the start pose before the first).

    **Reward**: the decrease of the summed true distances to the goals over the step, in units
    of ``D``. **Terminated** when every robot is within ``goal_tolerance_m`` of its goal;
    **truncated** after ``max_steps`` steps.

    **Seeding**: ``reset(seed=...)`` draws, from ``self.np_random``, the episode's noise seed
    (the YAML's ``noise_seed`` plus the draw) and the goals; the same seed and actions give the
    same episode exactly. ``info`` holds the true ``poses_m`` ``(n, 3)``, ``goals_m``,
    ``distances_m``, ``time_s``, the ``forcing`` applied and the episode's ``noise_seed``.
    """

    metadata = {'render_modes': ['rgb_array'], 'render_fps': 10}
    #: The controller section whose bounds and tolerance are the defaults.
    CONTROLLER_NODE = 'cell_controller_node'
    DEFAULT_CONFIG = 'cell_steering.yaml'

    def __init__(self, config: str | None = None, render_mode: str | None = None,
                 control_period_s: float = 1.0, max_steps: int = 500,
                 goal_distance_m: float = 20e-6, goal_tolerance_m: float | None = None,
                 distance_scale_m: float = 10e-6, max_amplitude_m_s2: float | None = None,
                 min_stiffness_n_m: float | None = None, max_stiffness_n_m: float | None = None,
                 stiffness_mapping: str = 'log', goals=None):
        if render_mode not in (None, *self.metadata['render_modes']):
            raise ValueError(f'render_mode must be None or rgb_array, got {render_mode!r}')
        self.render_mode = render_mode
        self.scenario = Scenario.from_config(
            find_config(self.DEFAULT_CONFIG) if config is None else config,
            self.CONTROLLER_NODE, one_robot=self._one_robot(), control_period_s=control_period_s,
            max_steps=max_steps, goal_distance_m=goal_distance_m,
            goal_tolerance_m=goal_tolerance_m, distance_scale_m=distance_scale_m,
            max_amplitude_m_s2=max_amplitude_m_s2, min_stiffness_n_m=min_stiffness_n_m,
            max_stiffness_n_m=max_stiffness_n_m, stiffness_mapping=stiffness_mapping)
        self._fixed_goals = None if goals is None else self._checked_goals(goals, 'goals')
        self.action_space = action_space()
        self.observation_space = observation_space(self.scenario.n)
        self._radii = np.array([(r.build.radius1_m, r.build.radius2_m)
                                for r in self.scenario.robots])
        self._ticker: DynamicsTicker | None = None

    @staticmethod
    def _one_robot() -> bool:
        return False

    def _checked_goals(self, goals, name: str) -> np.ndarray:
        try:
            return self.scenario.check_goals(goals)
        except ValueError as exc:
            raise ValueError(str(exc).replace('goals', name, 1)) from None

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        s = self.scenario
        self.noise_seed, goals, course = s.draw_episode(self.np_random)
        options = options or {}
        if 'goals' in options:
            goals = self._checked_goals(options['goals'], "options['goals']")
        elif self._fixed_goals is not None:
            goals = self._fixed_goals
        self.goals_m = goals
        self._set_course(course, options)
        self._ticker = DynamicsTicker(s.episode_values(self.noise_seed))
        # The ticker's clock starts at one period (a node clock at 0 has not started).
        self._t_ns = s.period_ns
        self._ticker.tick(self._t_ns)
        self._measured = s.start_poses
        self._take_tracked()
        self.steps = 0
        self.forcing_applied = np.array(self._ticker.sim.forcing_command)
        self._trail = [self.true_poses[:, :2].copy()]
        return self._observation(), self._info()

    def step(self, action):
        if self._ticker is None:
            raise RuntimeError('call reset() before step()')
        s = self.scenario
        forcing = s.forcing(action)
        before = self.true_poses
        self._ticker.command_forcing(tuple(float(v) for v in forcing), self._t_ns)
        self._t_ns += s.period_ns
        self._ticker.tick(self._t_ns)
        self._take_tracked()
        self.steps += 1
        self.forcing_applied = forcing
        after = self.true_poses
        self._trail.append(after[:, :2].copy())
        reward, terminated = self._evaluate(before, after)
        truncated = bool(self.steps >= s.max_steps and not terminated)
        return self._observation(), float(reward), bool(terminated), truncated, self._info()

    def render(self):
        if self.render_mode != 'rgb_array' or self._ticker is None:
            return None
        return draw_scene(np.array(self._trail), self.true_poses, self._radii,
                          **self._render_goal(), time_s=self.time_s)

    # ------------------------------------------------------------------ state
    @property
    def true_poses(self) -> np.ndarray:
        """Shape ``(n, 3)``: the simulated ``(x_m, y_m, heading_rad)`` of every robot."""
        return self._ticker.sim.poses

    @property
    def time_s(self) -> float:
        """Simulated time since the episode began [s]."""
        return self._ticker.sim_time_s

    @property
    def measured_poses(self) -> np.ndarray:
        """The poses the observation shows: the true ones, or the tracker's."""
        return self.true_poses if self._ticker.tracker is None else self._measured.copy()

    def _take_tracked(self) -> None:
        """Keep, per robot, the last tracked measurement that has arrived."""
        for _, frame in self._ticker.take_tracked(self._t_ns):
            self._measured = np.where(frame.seen[:, None], frame.poses, self._measured)

    def _observation(self) -> np.ndarray:
        return self.scenario.observation(self.measured_poses, self._goal_columns())

    def _info(self) -> dict[str, Any]:
        p = self.true_poses
        return {'poses_m': p, 'goals_m': self.goals_m.copy(),
                'distances_m': self.scenario.distances(p, self.goals_m),
                'time_s': self.time_s, 'forcing': np.array(self.forcing_applied, dtype=float),
                'noise_seed': self.noise_seed}

    # ------------------------------------------------------------------ the goal (RobotEnv
    # overrides these for a course)
    def _set_course(self, course: float, options: dict[str, Any]) -> None:
        """A point-goal environment has no course (the draw keeps the random stream)."""

    def _goal_columns(self):
        return self.goals_m

    def _evaluate(self, before: np.ndarray, after: np.ndarray) -> tuple[float, bool]:
        s = self.scenario
        d0, d1 = s.distances(before, self.goals_m), s.distances(after, self.goals_m)
        return float(s.point_reward(d0, d1)), bool(s.reached(d1))

    def _render_goal(self) -> dict[str, Any]:
        return {'goals_m': self.goals_m}
