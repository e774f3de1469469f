"""``CellVectorEnv``: many copies of ``bd_ros/Cell-v0`` stepped in one array call.

A :class:`~bd_ros.core.world.cell.Cell` has one forcing for all its robots, and the copies of a
vector environment each have their own. So the copies' robots are held here as one array of
``num_envs * n`` robots, each with its own forcing: the averaged rates' coefficients of all of
them come from one call of the cell's :func:`~bd_ros.core.world.cell.rate_coefficients` (with
per-robot amplitudes), and all of them advance through the cell's one stepper
(:class:`~bd_ros.core.model.averaged.RateTable`: sub-stepped RK4, each robot with the cell's
own sub-step count, the noise cells of the step as pieces), the same arithmetic a cell of the
copy's robots does. Each copy draws its episodes and noise from its own generator, as a
:class:`~bd_ros.core.world.cell.Cell` of its robots in :class:`~bd_ros.gym.cell_env.CellEnv` would.

Autoreset is gymnasium's next-step mode: the step after a copy terminates or truncates resets
it (its action is ignored, its reward is 0).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from bd_ros.core.model._kernels import grid_pieces
from bd_ros.core.model.averaged import RateTable
from bd_ros.core.model.angles import wrap_angle
from bd_ros.core.world.cell import _MAX_TURN, rate_coefficients
from bd_ros.core.model.noise import GridNormals, averaged_amplitudes
from bd_ros.core.model.params import G_SCALE
from bd_ros.core.world.build import noise_from_values

from .cell_env import CellEnv, action_space, observation_space
from .scenario import Scenario, find_config

__all__ = ['CellVectorEnv']


class CellVectorEnv(VectorEnv):
    """``num_envs`` independent copies of :class:`~bd_ros.gym.cell_env.CellEnv`, batched.

    Parameters
    ----------
    num_envs : int
        Number of copies (``>= 1``).
    config, control_period_s, max_steps, goal_distance_m, goal_tolerance_m, distance_scale_m,
    max_amplitude_m_s2, min_stiffness_n_m, max_stiffness_n_m, stiffness_mapping, goals
        As :class:`~bd_ros.gym.cell_env.CellEnv`.

    Notes
    -----
    Spaces: the single ones of :class:`CellEnv` batched (observations ``(num_envs, n, 6)``,
    actions ``(num_envs, 3)``). ``reset(seed=s)`` seeds copy ``i`` with ``s + i`` (a list:
    one seed per copy), as :class:`gymnasium.vector.SyncVectorEnv` seeds its environments,
    so copy ``i`` runs the episodes of ``CellEnv`` reset with seed ``s + i``. ``infos``:
    ``distances_m`` ``(num_envs, n)``, ``time_s`` and ``noise_seed`` ``(num_envs,)``, each with
    its ``_`` mask.

    What the batch does not do (use ``SyncVectorEnv`` of ``CellEnv`` instead), each refused
    with a ``ValueError``: the full model (``model: full``), the tracker
    (``tracking_rate_hz > 0``), a watchdog shorter than the control period, and, with thermal
    noise, a control period that is not a whole number of noise steps (``noise_step_s``).
    """

    metadata = {'render_modes': [], 'autoreset_mode': AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 64, config: str | None = None,
                 control_period_s: float = 1.0, max_steps: int = 500,
                 goal_distance_m: float = 20e-6, goal_tolerance_m: float | None = None,
                 distance_scale_m: float = 10e-6, max_amplitude_m_s2: float | None = None,
                 min_stiffness_n_m: float | None = None, max_stiffness_n_m: float | None = None,
                 stiffness_mapping: str = 'log', goals=None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or num_envs < 1:
            raise ValueError(f'num_envs must be an integer >= 1, got {num_envs!r}')
        s = self.scenario = Scenario.from_config(
            find_config(CellEnv.DEFAULT_CONFIG) if config is None else config,
            CellEnv.CONTROLLER_NODE, control_period_s=control_period_s, max_steps=max_steps,
            goal_distance_m=goal_distance_m, goal_tolerance_m=goal_tolerance_m,
            distance_scale_m=distance_scale_m, max_amplitude_m_s2=max_amplitude_m_s2,
            min_stiffness_n_m=min_stiffness_n_m, max_stiffness_n_m=max_stiffness_n_m,
            stiffness_mapping=stiffness_mapping)
        self._check_supported()
        self._fixed_goals = None if goals is None else s.check_goals(goals)
        self.num_envs = int(num_envs)
        self.render_mode = None
        self.single_action_space = action_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = observation_space(s.n)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._robot_arrays()
        N, n = self.num_envs, s.n
        self._x = np.zeros((N, n))
        self._y = np.zeros((N, n))
        self._phi = np.zeros((N, n))
        self._tau = np.zeros(N)
        self._time_s = np.zeros(N)
        self.steps = np.zeros(N, dtype=np.int64)
        self.goals_m = np.zeros((N, n, 2))
        self.noise_seeds = np.zeros(N, dtype=np.int64)
        self._normals: list[GridNormals | None] = [None] * N
        self._rngs: list[np.random.Generator] | None = None
        self._prev_done = np.zeros(N, dtype=bool)

    def _check_supported(self) -> None:
        s, v = self.scenario, self.scenario.values
        if v['model'] not in ('averaged', 'printed'):
            raise ValueError(f'config: model {v["model"]!r}: the batched environment steps the '
                             'averaged models only (use SyncVectorEnv of CellEnv)')
        if v['tracking_rate_hz'] > 0:
            raise ValueError('config: tracking_rate_hz > 0: the batched environment has no '
                             'tracker (use SyncVectorEnv of CellEnv)')
        if 0 < v['forcing_timeout_s'] < s.control_period_s:
            raise ValueError('config: forcing_timeout_s is shorter than control_period_s: '
                             'the watchdog would act within a step (use SyncVectorEnv of '
                             'CellEnv)')
        self._noise = noise_from_values(v)
        if self._noise.thermal:
            cells = s.control_period_s / self._noise.step_s
            if abs(cells - round(cells)) > 1e-9 * cells:
                raise ValueError(f'control_period_s = {s.control_period_s!r} must be a whole '
                                 f'number of noise steps (noise_step_s = '
                                 f'{self._noise.step_s!r}) with thermal noise')

    def _robot_arrays(self) -> None:
        """The robots' groups that the forcing does not change, tiled over the copies (the
        paper's groups of :meth:`RobotParams.dimensionless`)."""
        robots = self.scenario.robots
        N = self.num_envs
        tile = lambda v: np.tile(np.asarray(v, dtype=float), N)   # noqa: E731
        groups = [r.build.dimensionless(stiffness_n_m=1.0) for r in robots]
        self._spring = np.tile([r.build.robot_type == 'spring' for r in robots], N)
        self._eps = tile([p.eps for p in groups])
        self._gamma = tile([p.gamma for p in groups])
        self._mu = tile([p.mu for p in groups])
        # K is linear in the stiffness: K per N/m of the commanded stiffness.
        self._K_per_stiffness = tile([p.K * r.stiffness_scale if r.build.robot_type == 'spring'
                                      else 0.0 for p, r in zip(groups, robots)])
        self._L = np.array([r.build.rest_length_m for r in robots])
        self._omega = float(robots[0].build.omega_rad_s)
        V = self._L * self._omega
        bg = np.array(self._noise.background_velocity_m_s)
        self._background = np.tile(bg[None, :] / V[:, None], (N, 1))         # (N n, 2)
        self._amplitudes = (np.tile(np.array([averaged_amplitudes(r.build, self._noise)
                                              for r in robots]), (N, 1))
                            if self._noise.thermal else None)
        self._variant = 'printed' if self.scenario.values['model'] == 'printed' else 'averaged'

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None):
        N = self.num_envs
        if seed is None:
            seeds = [None] * N
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(N)]
        else:
            seeds = list(seed)
            if len(seeds) != N:
                raise ValueError(f'seed: {len(seeds)} seeds for {N} environments')
        super().reset(seed=seeds[0])
        if self._rngs is None or seed is not None:
            self._rngs = [seeding.np_random(sd)[0] for sd in seeds]
        goals = None
        if options and 'goals' in options:
            g = np.asarray(options['goals'], dtype=float)
            goals = np.broadcast_to(g, (N,) + g.shape[-2:]) if g.ndim == 2 else g
            for i in range(N):
                self.scenario.check_goals(goals[i])
        for i in range(N):
            self._reset_copy(i, None if goals is None else goals[i])
        self._prev_done[:] = False
        return self._observations(), self._infos()

    def step(self, actions):
        s = self.scenario
        N, n = self.num_envs, s.n
        actions = np.asarray(actions, dtype=float)
        if actions.shape != (N, 3):
            raise ValueError(f'actions must have shape ({N}, 3), got {actions.shape}')
        forcing = s.forcing(actions)
        before = s.distances(self._poses(), self.goals_m)
        self._advance(forcing)
        self.steps += 1
        after = s.distances(self._poses(), self.goals_m)
        rewards = s.point_reward(before, after)
        terminated = s.reached(after)
        truncated = (self.steps >= s.max_steps) & ~terminated
        # Next-step autoreset: the copies done last step start a new episode instead.
        for i in np.flatnonzero(self._prev_done):
            self._reset_copy(i)
        done = self._prev_done
        rewards[done] = 0.0
        terminated[done] = False
        truncated[done] = False
        self._prev_done = terminated | truncated
        return self._observations(), rewards, terminated, truncated, self._infos()

    # ------------------------------------------------------------------ internals
    def _reset_copy(self, i: int, goals=None) -> None:
        """Copy ``i``'s new episode, drawn as :meth:`CellEnv.reset` draws it."""
        s = self.scenario
        seed, drawn, _ = s.draw_episode(self._rngs[i])
        if goals is None:
            goals = drawn if self._fixed_goals is None else self._fixed_goals
        self.goals_m[i] = goals
        self.noise_seeds[i] = seed
        start = s.start_poses
        self._x[i] = start[:, 0] / self._L
        self._y[i] = start[:, 1] / self._L
        self._phi[i] = wrap_angle(start[:, 2])
        self._tau[i] = 0.0
        self._time_s[i] = 0.0
        self.steps[i] = 0
        if self._noise.thermal:
            self._normals[i] = GridNormals(seed, range(s.n), 3)

    def _advance(self, forcing: np.ndarray) -> None:
        """Every copy's robots by one control period under its own forcing, in one call."""
        n = self.scenario.n
        a = np.repeat(forcing[:, 0], n) / G_SCALE
        b = np.repeat(forcing[:, 1], n) / G_SCALE
        K = self._K_per_stiffness * np.repeat(forcing[:, 2], n)
        table = RateTable(*rate_coefficients(self._spring, self._eps, self._gamma, self._mu,
                                             K, a, b, self._variant))
        dtau = self.scenario.control_period_s * self._omega
        dts, extras = self._pieces(dtau)
        x, y, phi = table.advance(self._x.ravel(), self._y.ravel(), self._phi.ravel(), dts,
                                  extras, _MAX_TURN)
        shape = self._x.shape
        self._x, self._y, self._phi = x.reshape(shape), y.reshape(shape), phi.reshape(shape)
        self._tau += dtau
        self._time_s += self.scenario.control_period_s

    def _pieces(self, dtau: float) -> tuple[np.ndarray, np.ndarray]:
        """Durations ``(m,)`` and extra rates ``(m, num_envs n, 3)`` of the step's pieces: the
        background, and each copy's noise cells of its own time (every copy's step covers the
        same number of whole cells, by the check on the control period)."""
        N, n = self.num_envs, self.scenario.n
        if not self._noise.thermal:
            extras = np.zeros((1, N * n, 3))
            extras[0, :, :2] = self._background
            return np.array([dtau]), extras
        h = self._noise.step_s * self._omega
        firsts = []
        dts = None
        for i in range(N):
            js, d = grid_pieces(float(self._tau[i]), float(self._tau[i]) + dtau, h)
            if dts is None:
                dts = d
            firsts.append(int(js[0]))
        m = dts.size
        xi = np.concatenate([self._normals[i].cells(j0, j0 + m) for i, j0 in enumerate(firsts)],
                            axis=1) * self._amplitudes
        xi[:, :, :2] += self._background
        return dts, np.ascontiguousarray(xi)

    def _poses(self) -> np.ndarray:
        """Shape ``(num_envs, n, 3)``: every robot's ``(x_m, y_m, heading_rad)``."""
        L = self._L
        return np.stack([self._x * L, self._y * L, wrap_angle(self._phi)], axis=-1)

    def _observations(self) -> np.ndarray:
        return self.scenario.observation(self._poses(), self.goals_m)

    def _infos(self) -> dict[str, Any]:
        N = self.num_envs
        mask = np.ones(N, dtype=bool)
        return {'distances_m': self.scenario.distances(self._poses(), self.goals_m),
                '_distances_m': mask,
                'time_s': self._time_s.copy(), '_time_s': mask,
                'noise_seed': self.noise_seeds.copy(), '_noise_seed': mask}
