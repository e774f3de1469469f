"""What an environment is built from: the robots of a YAML, the action scaling, goals, reward.

One :class:`Scenario` serves the single environments (:class:`~bd_ros.gym.cell_env.CellEnv`,
:class:`~bd_ros.gym.robot_env.RobotEnv`) and the batched one
(:class:`~bd_ros.gym.vector_env.CellVectorEnv`), so that both scale actions, draw episodes,
observe and reward by the same code.

Conventions (docs/gym.md):

* **Action** ``u`` in ``[-1, 1]^3`` (values outside are clipped): ``a = A u0``, ``b = A u1``
  [m/s^2] with ``A = max_amplitude_m_s2``; the commanded stiffness is ``exp(log s_lo +
  (u2 + 1) / 2 (log s_hi - log s_lo))`` [N/m] (``stiffness_mapping='log'``, the default: the
  steering acts through the logarithm of the stiffness; a zero ``min_stiffness_n_m`` means
  ``1e-3 max_stiffness_n_m``, as the planner's lowest) or ``s_lo + (u2 + 1) / 2 (s_hi -
  s_lo)`` (``'linear'``).
* **Observation**, shape ``(n, 6)``, float64, row ``i`` for robot ``i``: ``x / D, y / D,
  cos(heading), sin(heading), gx / D, gy / D``, positions in the odom frame [m] over the
  distance scale ``D = distance_scale_m``; ``(gx, gy)`` is the goal point, or, for a course
  goal (:class:`~bd_ros.gym.robot_env.RobotEnv`), the last two columns are ``cos, sin`` of the
  course. With the configuration's tracker on, the pose columns are the robot's last tracked
  measurement that has arrived (its start pose until the first one).
* **Reward** of a step: the decrease of the summed distances to the goal points over the
  step, in units of ``D`` (course goal: the displacement along the course, in units of ``D``).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bd_ros.config import (CELL_CONTROLLER_PARAMS, CONTROLLER_PARAMS, defaults, load_params_file,
                           read_yaml)
from bd_ros.core.world.cell import CellRobot
from bd_ros.core.model.params import finite_number
from bd_ros.core.world.build import cell_robots_from_values

__all__ = ['Scenario', 'STIFFNESS_MAPPINGS', 'OBS_COLUMNS', 'controller_values', 'find_config']

#: How the third action component maps to the stiffness.
STIFFNESS_MAPPINGS = ('log', 'linear')
#: Columns of an observation row.
OBS_COLUMNS = ('x', 'y', 'cos_heading', 'sin_heading', 'goal_x', 'goal_y')
#: The planner's lowest stiffness when the lower bound is zero, as a fraction of the highest
#: (EnsemblePlanner does the same).
_ZERO_MIN_FRACTION = 1e-3
#: Noise seeds are 32-bit, as the dynamics node's noise_seed parameter.
_SEED_RANGE = 2 ** 32


def find_config(name: str) -> str:
    """The path of the shipped ``config/NAME``: the source tree's, else the installed
    ``share/bd_ros/config`` one (no ament index needed)."""
    here = Path(__file__).resolve().parent.parent.parent / 'config' / name
    if here.is_file():
        return str(here)
    installed = Path(sys.prefix) / 'share' / 'bd_ros' / 'config' / name
    if installed.is_file():
        return str(installed)
    raise FileNotFoundError(f'cannot find config/{name}')


def _has_section(path: str, node: str) -> bool:
    """True if the YAML has a section that :func:`load_params_file` would read for ``node``
    other than the wildcard."""
    doc = read_yaml(path)
    return isinstance(doc, dict) and any(
        k in (node, '/' + node) or str(k).endswith('/' + node) for k in doc)


def controller_values(path: str, node: str) -> dict[str, Any]:
    """The parameters of controller ``node`` in the YAML at ``path``, or that node's declared
    defaults when the file has no section for it."""
    if _has_section(path, node):
        return load_params_file(path, node)
    return defaults(CELL_CONTROLLER_PARAMS if node == 'cell_controller_node'
                    else CONTROLLER_PARAMS)


def _positive(name: str, v, allow_zero: bool = False) -> float:
    v = finite_number(name, v)
    if v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f'{name} must be {">= 0" if allow_zero else "> 0"}, got {v!r}')
    return v


@dataclass
class Scenario:
    """The robots, the bounds of the action, the goals and the reward of an environment.

    Built by :meth:`from_config`; see the module docstring for the conventions.

    Attributes
    ----------
    values : dict
        The dynamics node's parameters of the cell (``robots`` non-empty), as the node reads
        them from the YAML.
    robots : tuple of CellRobot
        The robots, in order (their builds and start poses).
    controller : dict
        The controller section's parameters (its declared defaults if the file has none).
    max_amplitude_m_s2, min_stiffness_n_m, max_stiffness_n_m : float
        The action's bounds (``min_stiffness_n_m`` as used: positive with the log mapping).
    stiffness_mapping : {'log', 'linear'}
    control_period_s : float
        Simulated time one action is held [s] (a whole number of nanoseconds).
    goal_tolerance_m, distance_scale_m, goal_distance_m : float
    max_steps : int
    """

    values: dict[str, Any]
    robots: tuple[CellRobot, ...]
    controller: dict[str, Any]
    max_amplitude_m_s2: float
    min_stiffness_n_m: float
    max_stiffness_n_m: float
    stiffness_mapping: str
    control_period_s: float
    goal_tolerance_m: float
    distance_scale_m: float
    goal_distance_m: float
    max_steps: int

    @classmethod
    def from_config(cls, config: str, controller_node: str, *, one_robot: bool = False,
                    control_period_s: float = 1.0, max_steps: int = 500,
                    goal_distance_m: float = 20e-6, goal_tolerance_m: float | None = None,
                    distance_scale_m: float = 10e-6, max_amplitude_m_s2: float | None = None,
                    min_stiffness_n_m: float | None = None,
                    max_stiffness_n_m: float | None = None,
                    stiffness_mapping: str = 'log') -> 'Scenario':
        """Read ``config`` (a ``--params-file`` YAML) as the nodes do.

        The robots, their noise and tracker are the ``dynamics_node`` section's (a one-robot
        section, without ``robots``, is a cell of one robot named ``robot``). Bounds and the
        goal tolerance left ``None`` are ``controller_node``'s (``cell_controller_node`` or
        ``heading_controller_node``: what the package's controller may command), which must lie
        within the dynamics node's limits. ``ValueError`` names the argument at fault.
        """
        if not isinstance(config, str) or not config:
            raise ValueError(f'config must be the path of a YAML file, got {config!r}')
        values = load_params_file(config, 'dynamics_node')
        if not values['robots']:
            values = dict(values, robots=['robot'])
        elif one_robot:
            raise ValueError(f'config: {config} describes a cell of {len(values["robots"])} '
                             'robots; this environment steers one (use bd_ros/Cell-v0)')
        if values['model'] not in ('averaged', 'printed', 'full'):
            raise ValueError(f'config: unknown model {values["model"]!r}')
        robots = tuple(cell_robots_from_values(values))
        ctl = controller_values(config, controller_node)
        pick = lambda v, key: ctl[key] if v is None else v      # noqa: E731
        A = _positive('max_amplitude_m_s2', pick(max_amplitude_m_s2, 'max_amplitude_m_s2'))
        s_hi = _positive('max_stiffness_n_m', pick(max_stiffness_n_m, 'max_stiffness_n_m'))
        s_lo = _positive('min_stiffness_n_m', pick(min_stiffness_n_m, 'min_stiffness_n_m'),
                         allow_zero=True)
        if s_lo > s_hi:
            raise ValueError(f'min_stiffness_n_m ({s_lo!r}) must not exceed max_stiffness_n_m '
                             f'({s_hi!r})')
        if A > values['max_amplitude_m_s2']:
            raise ValueError(f'max_amplitude_m_s2 = {A!r} exceeds the dynamics node\'s limit '
                             f'{values["max_amplitude_m_s2"]!r} (config)')
        if s_hi > values['max_stiffness_n_m']:
            raise ValueError(f'max_stiffness_n_m = {s_hi!r} exceeds the dynamics node\'s limit '
                             f'{values["max_stiffness_n_m"]!r} (config)')
        if stiffness_mapping not in STIFFNESS_MAPPINGS:
            raise ValueError(f"stiffness_mapping must be one of {', '.join(STIFFNESS_MAPPINGS)}"
                             f', got {stiffness_mapping!r}')
        if stiffness_mapping == 'log' and s_lo == 0:
            s_lo = _ZERO_MIN_FRACTION * s_hi
        period_ns = round(_positive('control_period_s', control_period_s) * 1e9)
        if period_ns < 1:
            raise ValueError(f'control_period_s must be at least 1 ns, got {control_period_s!r}')
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
                or max_steps < 1:
            raise ValueError(f'max_steps must be an integer >= 1, got {max_steps!r}')
        tol = _positive('goal_tolerance_m', pick(goal_tolerance_m, 'goal_tolerance_m'))
        return cls(values=values, robots=robots, controller=ctl, max_amplitude_m_s2=A,
                   min_stiffness_n_m=s_lo, max_stiffness_n_m=s_hi,
                   stiffness_mapping=stiffness_mapping, control_period_s=period_ns / 1e9,
                   goal_tolerance_m=tol,
                   distance_scale_m=_positive('distance_scale_m', distance_scale_m),
                   goal_distance_m=_positive('goal_distance_m', goal_distance_m),
                   max_steps=int(max_steps))

    # ------------------------------------------------------------------ sizes
    @property
    def n(self) -> int:
        """Number of robots."""
        return len(self.robots)

    @property
    def period_ns(self) -> int:
        return round(self.control_period_s * 1e9)

    @property
    def start_poses(self) -> np.ndarray:
        """Shape ``(n, 3)``: each robot's start ``(x_m, y_m, heading_rad)``."""
        return np.array([r.initial_pose for r in self.robots], dtype=float)

    # ------------------------------------------------------------------ actions
    def forcing(self, action) -> np.ndarray:
        """The forcings ``(a, b, stiffness)`` [m/s^2, m/s^2, N/m] of actions of shape
        ``(..., 3)`` (clipped to ``[-1, 1]``; ``ValueError`` if not finite)."""
        u = np.asarray(action, dtype=float)
        if u.shape[-1:] != (3,):
            raise ValueError(f'action must have 3 components (a, b, stiffness), got shape '
                             f'{u.shape}')
        if not np.all(np.isfinite(u)):
            raise ValueError(f'action must be finite, got {action!r}')
        u = np.clip(u, -1.0, 1.0)
        f = np.empty(u.shape)
        f[..., :2] = self.max_amplitude_m_s2 * u[..., :2]
        w = 0.5 * (u[..., 2] + 1.0)
        lo, hi = self.min_stiffness_n_m, self.max_stiffness_n_m
        if self.stiffness_mapping == 'log':
            f[..., 2] = np.exp(math.log(lo) + w * (math.log(hi) - math.log(lo)))
        else:
            f[..., 2] = lo + w * (hi - lo)
        # The bounds exactly, whatever the rounding of the map.
        f[..., 2] = np.clip(f[..., 2], lo, hi)
        return f

    def action(self, forcing) -> np.ndarray:
        """The action that commands ``forcing`` ``(a, b, stiffness)`` (the inverse of
        :meth:`forcing`, clipped to ``[-1, 1]``)."""
        a, b, s = (float(v) for v in forcing)
        lo, hi = self.min_stiffness_n_m, self.max_stiffness_n_m
        if self.stiffness_mapping == 'log':
            w = (math.log(max(s, lo)) - math.log(lo)) / (math.log(hi) - math.log(lo)) \
                if hi > lo else 0.5
        else:
            w = (s - lo) / (hi - lo) if hi > lo else 0.5
        u = np.array([a / self.max_amplitude_m_s2, b / self.max_amplitude_m_s2, 2 * w - 1])
        return np.clip(u, -1.0, 1.0)

    # ------------------------------------------------------------------ episodes
    def draw_episode(self, rng: np.random.Generator) -> tuple[int, np.ndarray, float]:
        """The random parts of an episode, drawn from ``rng`` in this order: the noise seed
        (the configuration's ``noise_seed`` plus a uniform 32-bit draw, modulo ``2^32``), each
        robot's goal point (at ``U(0.5, 1) goal_distance_m`` from its start in a uniform
        direction) and a course (uniform in ``(-pi, pi]``, used by course goals). Returns
        ``(noise_seed, goals (n, 2) [m], course_rad)``."""
        seed = (int(self.values['noise_seed']) + int(rng.integers(_SEED_RANGE))) % _SEED_RANGE
        d = self.goal_distance_m * rng.uniform(0.5, 1.0, self.n)
        th = rng.uniform(-math.pi, math.pi, self.n)
        goals = self.start_poses[:, :2] + np.column_stack([d * np.cos(th), d * np.sin(th)])
        course = float(rng.uniform(-math.pi, math.pi))
        return seed, goals, course

    def check_goals(self, goals) -> np.ndarray:
        """``goals`` as an ``(n, 2)`` array of finite positions [m] (``ValueError`` else)."""
        g = np.asarray(goals, dtype=float)
        if g.shape != (self.n, 2) or not np.all(np.isfinite(g)):
            raise ValueError(f'goals must be {self.n} finite (x_m, y_m) points, got {goals!r}')
        return g

    def episode_values(self, noise_seed: int) -> dict[str, Any]:
        """The dynamics parameters of an episode: the configuration's with the episode's noise
        seed, and one tick per control period (the full model then integrates each period
        whole)."""
        return dict(self.values, noise_seed=int(noise_seed),
                    update_rate_hz=1.0 / self.control_period_s)

    # ------------------------------------------------------------------ observing
    def observation(self, poses, goal_columns) -> np.ndarray:
        """Observations of shape ``(..., n, 6)`` from ``poses`` ``(..., n, 3)`` [m, rad] and
        the goal columns ``(..., n, 2)`` (points [m], scaled here; or ``cos, sin`` of a course,
        passed as they are with ``goal_columns`` a tuple ``('course', array)``)."""
        p = np.asarray(poses, dtype=float)
        D = self.distance_scale_m
        obs = np.empty(p.shape[:-1] + (6,))
        obs[..., 0] = p[..., 0] / D
        obs[..., 1] = p[..., 1] / D
        obs[..., 2] = np.cos(p[..., 2])
        obs[..., 3] = np.sin(p[..., 2])
        if isinstance(goal_columns, tuple):
            obs[..., 4:6] = goal_columns[1]
        else:
            obs[..., 4:6] = np.asarray(goal_columns, dtype=float) / D
        return obs

    def poses_from_observation(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """``(poses (..., n, 3) [m, rad], goal points (..., n, 2) [m])`` from observations
        (the inverse of :meth:`observation` for point goals)."""
        o = np.asarray(obs, dtype=float)
        D = self.distance_scale_m
        poses = np.stack([o[..., 0] * D, o[..., 1] * D, np.arctan2(o[..., 3], o[..., 2])],
                         axis=-1)
        return poses, o[..., 4:6] * D

    def distances(self, poses, goals) -> np.ndarray:
        """Distances [m] of the robots at ``poses`` ``(..., n, 3)`` from ``goals``
        ``(..., n, 2)``."""
        p = np.asarray(poses)
        return np.hypot(p[..., 0] - goals[..., 0], p[..., 1] - goals[..., 1])

    def point_reward(self, before, after) -> np.ndarray:
        """Reward of a step that took the distances ``before`` ``(..., n)`` to ``after``."""
        return (np.sum(before, axis=-1) - np.sum(after, axis=-1)) / self.distance_scale_m

    def reached(self, distances) -> np.ndarray:
        """True where every robot is within the goal tolerance (``distances`` ``(..., n)``)."""
        return np.all(np.asarray(distances) <= self.goal_tolerance_m, axis=-1)

