"""A fluid cell: several robots of different build in one oscillating fluid, one forcing for all.

The forcing is the fluid's (physics.md section 6): every robot feels the same elliptic
``g = (-a sin wt, b cos wt)`` at the same phase. What differs is the build of each robot
(radii, rest length, excess mass, spring, rod amplitude) and its pose. A command
``(a, b, stiffness)`` gives spring robot ``i`` the stiffness ``stiffness_scale_i * stiffness``;
a rod robot keeps its own length oscillation (``rod_amplitude_m`` of its build).

The averaged models are vectorized over robots: when the forcing changes, the coefficients of
the rotation rate and of the velocity along ``sigma`` (trigonometric polynomials of degree <= 2
in the heading) are computed for all robots at once from their closed forms (docs/cell.md
section 1; a general periodic forcing's robot by robot by
:class:`~bd_ros.core.model.averaged.MeanRates`), in the one form the integrator takes
(:class:`~bd_ros.core.model.averaged.RateTable`). A tick takes all robots through its pieces
(one, or the noise cells with thermal noise or a background flow) in one call of the one RK4,
:func:`~bd_ros.core.model._kernels.averaged_pieces`, each robot with its own sub-step count:
robot ``i`` moves as it would alone, to the last bit (the single-robot
:class:`~bd_ros.core.world.simulator.Simulator` is a cell of one). The full model runs each
robot through the compiled kernels of :mod:`bd_ros.core.model.full`.

Dilute cells only: no hydrodynamic interaction or contact between robots is modelled;
:meth:`Cell.close_pairs` finds the pairs for which that assumption fails.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from ..model._kernels import grid_pieces, trig_py
from ..model.angles import wrap_angle
from ..model.averaged import (MAX_TURN, VARIANTS, MeanRates, RateTable, RectilinearState,
                              motion_regime)
from ..model.forcing import Forcing
from ..model.full import FullModel
from ..model.noise import (GridNormals, NoiseSettings, averaged_amplitudes, grid_segments,
                           sphere_force_amplitudes)
from ..model.params import G_SCALE, RobotParams, finite_number
from .proximity import overlapping_pairs

__all__ = ['MODELS', 'Prediction', 'CellRobot', 'Cell', 'CellPrediction', 'rate_coefficients']

#: The models a simulation can run: the averaged variants and the full equations.
MODELS = VARIANTS + ('full',)
#: Most noise cells per robot handed to the compiled kernel at once (a long tick on a fine
#: grid goes in chunks, so its normals need not all be held at once).
CHUNK_CELLS = 4096
#: Largest heading change [rad] of one RK4 sub-step (MeanRates.step's default).
_MAX_TURN = MAX_TURN


@dataclass(frozen=True)
class Prediction:
    """What the averaged model predicts for the current forcing.

    Attributes
    ----------
    regime : {'straight', 'rotating', 'still'}
        See :func:`~bd_ros.core.model.averaged.motion_regime`.
    states : tuple of RectilinearState
        All rectilinear states, carrying the robot's SI scales.
    validity_problems : tuple of str
        Small parameters that are not small (empty: the averaged model holds).
    """

    regime: str
    states: tuple[RectilinearState, ...]
    validity_problems: tuple[str, ...]

    @property
    def stable_states(self) -> tuple[RectilinearState, ...]:
        return tuple(s for s in self.states if s.stable)


@dataclass(frozen=True)
class CellRobot:
    """One robot of a cell.

    Attributes
    ----------
    name : str
        Its name in the cell (unique).
    build : RobotParams
        Its physical build. ``build.stiffness_n_m`` is not used: the spring's stiffness is
        ``stiffness_scale`` times the cell's commanded stiffness. ``viscosity_pa_s`` and
        ``omega_rad_s`` must equal those of every other robot of the cell (one fluid).
    stiffness_scale : float
        Its spring's stiffness relative to the commanded one (``>= 0``; spring robots).
    initial_pose : tuple (x_m, y_m, heading_rad)
        Where it starts and returns to on :meth:`Cell.reset`.
    """

    name: str
    build: RobotParams = RobotParams()
    stiffness_scale: float = 1.0
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f'robot name must be a non-empty string, got {self.name!r}')
        s = finite_number(f'robot {self.name}: stiffness_scale', self.stiffness_scale)
        if s < 0:
            raise ValueError(f'robot {self.name}: stiffness_scale must be >= 0, got {s!r}')
        if len(self.initial_pose) != 3:
            raise ValueError(f'robot {self.name}: initial_pose must be (x_m, y_m, heading_rad)')
        for what, v in zip(('x', 'y', 'heading'), self.initial_pose):
            finite_number(f'robot {self.name}: initial {what}', v)


def rate_coefficients(kind_spring: np.ndarray, eps: np.ndarray, gamma: np.ndarray,
                      mu: np.ndarray, K: np.ndarray, a: float, b: float,
                      variant: str = 'averaged') -> tuple[np.ndarray, np.ndarray]:
    """Trigonometric coefficients of the averaged rates under the elliptic forcing.

    For each robot, ``dphi/dt`` and the velocity along ``sigma`` are
    ``c0 + a1 cos phi + b1 sin phi + a2 cos 2phi + b2 sin 2phi`` (dimensionless time); the
    closed forms are docs/cell.md section 1 (physics.md sections 3 and 4).

    Parameters
    ----------
    kind_spring : ndarray of bool, shape (n,)
        True for a spring robot, False for a rod (``lt = sin t``).
    eps, gamma, mu, K : ndarray, shape (n,)
        The robots' groups (``K`` is ignored for rods).
    a, b : float
        Forcing amplitudes (dimensionless, ``g = (-a sin t, b cos t)``).
    variant : {'averaged', 'printed'}

    Returns
    -------
    rotation, velocity : ndarray, shape (n, 5)
        Columns ``[c0, a1, b1, a2, b2]`` of ``dphi/dt`` and of ``v . sigma``.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    n = kind_spring.shape[0]
    G = 0.5 * a * b                                   # <g1^tau g2>
    # U = u0 + u1 sin phi + u2 sin 2phi (docs/cell.md sec. 1).
    spring_den = 2.0 * (1.0 + K * K)
    u0 = np.where(kind_spring, -gamma * a * b / spring_den, 0.0)
    u1 = np.where(kind_spring, 0.0, 0.5 * a)
    u2 = np.where(kind_spring, gamma * K * (a * a - b * b) / (2.0 * spring_den), 0.0)
    e2 = eps * eps
    rot = np.zeros((n, 5))
    vel = np.zeros((n, 5))
    sign = 1.0 if variant == 'averaged' else -1.0
    rot[:, 0] = e2 * gamma * (u0 + sign * gamma * G)
    rot[:, 2] = e2 * gamma * u1
    rot[:, 4] = e2 * gamma * u2
    if variant == 'averaged':                         # -(eps^2 mu / 2)(3U + gamma G)
        vel[:, 0] = -0.5 * e2 * mu * (3.0 * u0 + gamma * G)
        vel[:, 2] = -1.5 * e2 * mu * u1
        vel[:, 4] = -1.5 * e2 * mu * u2
    else:                                             # -eps^2 mu U (eq. X-phi-final)
        vel[:, 0] = -e2 * mu * u0
        vel[:, 2] = -e2 * mu * u1
        vel[:, 4] = -e2 * mu * u2
    return rot, vel


@dataclass(frozen=True)
class CellPrediction:
    """What the averaged model predicts for every robot of a cell under the current forcing.

    Arrays of shape ``(n,)``, in the cell's order. The stable state given is, as in the
    single-robot diagnostics, the first stable rectilinear state by heading in ``(-pi, pi]``;
    NaN where there is none (``regime`` not ``'straight'``).

    Attributes
    ----------
    regime : ndarray of str
        ``'straight'``, ``'rotating'`` or ``'still'`` (see
        :func:`~bd_ros.core.model.averaged.motion_regime`).
    stable_heading_rad, speed_m_s, course_rad, time_constant_s : ndarray of float
    """

    regime: np.ndarray
    stable_heading_rad: np.ndarray
    speed_m_s: np.ndarray
    course_rad: np.ndarray
    time_constant_s: np.ndarray


class Cell:
    """Robots of different build in one fluid, under one forcing, advanced in SI time.

    Parameters
    ----------
    robots : sequence of CellRobot
        At least one; unique names; one fluid (equal ``viscosity_pa_s`` and ``omega_rad_s``).
    model : {'averaged', 'printed', 'full'}
    forcing : tuple (a, b, stiffness)
        ``a``, ``b`` in m/s^2; the commanded stiffness [N/m] (``None``: the first robot's
        ``build.stiffness_n_m``).
    noise : NoiseSettings, optional
        Thermal noise and background drift (one fluid: one temperature and one background
        velocity for all). Robot ``i`` draws noise stream ``streams[i]``.
    harmonics : Forcing, optional
        A general periodic forcing (dimensionless harmonics, amplitudes in m/s^2) used instead
        of the elliptic ``(a, b)``; commands then only change the stiffness. Its rates come
        from :class:`~bd_ros.core.model.averaged.MeanRates` robot by robot, the elliptic
        forcing's from their closed forms (:func:`rate_coefficients`) for all robots at once.
    streams : sequence of int, optional
        The noise stream of each robot (default ``0 .. n-1``).

    Raises ``ValueError`` naming the robot and the value at fault. The state is kept in arrays
    of shape ``(n,)``, in the order of ``robots``.
    """

    def __init__(self, robots: Sequence[CellRobot], model: str = 'averaged',
                 forcing: tuple[float, float, float | None] = (0.0, 0.0, None),
                 noise: NoiseSettings | None = None, harmonics: Forcing | None = None,
                 streams: Sequence[int] | None = None):
        robots = tuple(robots)
        if model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
        if not robots:
            raise ValueError('a cell needs at least one robot')
        names = [r.name for r in robots]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f'robot name {name!r} appears twice')
        first = robots[0].build
        for r in robots[1:]:
            for field in ('viscosity_pa_s', 'omega_rad_s'):
                if getattr(r.build, field) != getattr(first, field):
                    raise ValueError(
                        f'robot {r.name}: {field} = {getattr(r.build, field)!r} differs from '
                        f'robot {robots[0].name}\'s {getattr(first, field)!r} (one fluid)')
        self.robots, self.model, self.names = robots, model, tuple(names)
        self.n = len(robots)
        self.streams = tuple(range(self.n)) if streams is None else tuple(int(i) for i in streams)
        if len(self.streams) != self.n:
            raise ValueError(f'streams must name one noise stream per robot ({self.n}), got '
                             f'{len(self.streams)}')
        self._harmonics = harmonics
        self.omega_rad_s = float(first.omega_rad_s)
        self._groups()
        self.tau = 0.0
        self._x = np.zeros(self.n)
        self._y = np.zeros(self.n)
        self._phi = np.zeros(self.n)
        self._steppers: list | None = None
        self._predictions: list[Prediction] | None = None
        self.set_poses(self.initial_poses)
        a, b, k = forcing
        self._normals = None
        self.set_forcing(a, b, first.stiffness_n_m if k is None else k)
        self.set_noise(NoiseSettings() if noise is None else noise)

    def set_noise(self, noise: NoiseSettings) -> None:
        """Thermal noise and background drift from now on (the noise stays a function of
        the seed, the robot's index and simulated time)."""
        self.noise = noise
        self._background = np.array(noise.background_velocity_m_s)[None, :] / \
            self.velocity_scale_m_s[:, None]
        if noise.thermal:
            width = 4 if self.model == 'full' else 3
            if (self._normals is None or self._normals.seed != noise.seed
                    or self._normals.width != width):
                self._normals = GridNormals(noise.seed, self.streams, width)
            amp = sphere_force_amplitudes if self.model == 'full' else averaged_amplitudes
            self._amplitudes = np.array([amp(r.build, noise) for r in self.robots])
        else:
            self._normals = None
        if self.model == 'full':
            self._set_external(None)

    # ------------------------------------------------------------------ construction
    def _groups(self) -> None:
        """The robots' scales and the paper's groups that do not depend on the command
        (RobotParams.dimensionless, as arrays)."""
        b = [r.build for r in self.robots]
        col = lambda f: np.array([getattr(x, f) for x in b], dtype=float)   # noqa: E731
        self.is_spring = np.array([x.robot_type == 'spring' for x in b])
        self.rest_length_m = col('rest_length_m')
        self.stiffness_scale = np.array([r.stiffness_scale for r in self.robots], dtype=float)
        self.initial_poses = np.array([r.initial_pose for r in self.robots], dtype=float)
        r1, r2 = col('radius1_m'), col('radius2_m')
        eta, L, om = col('viscosity_pa_s'), self.rest_length_m, self.omega_rad_s
        R = 0.5 * (r1 + r2)
        R1 = r1 / R
        R2 = 2.0 - R1
        self._R1, self._R2 = R1, R2
        kappa = R1 * R2
        delta = 3.0 * R / (4.0 * L)
        m = col('excess_mass_kg') * G_SCALE / (6 * math.pi * eta * R * L * om)
        eps = np.where(self.is_spring, m, col('rod_amplitude_m') / L)
        alpha = np.where(self.is_spring, 1.0, m / np.where(eps == 0, 1.0, eps))
        self._eps, self._kappa = eps, kappa
        self._gamma = 2.0 * alpha / kappa
        self._mu = delta * alpha * (R1 - R2)
        self._stiffness_unit = 6 * math.pi * eta * R * om       # k* = stiffness / this
        self.velocity_scale_m_s = L * om

    def _set_build(self, i: int, build: RobotParams) -> None:
        """Robot ``i`` of another build from now on (its state and the command kept; the
        command applied next takes the build into account)."""
        robots = list(self.robots)
        robots[i] = replace(robots[i], build=build)
        self.robots = tuple(robots)
        self._groups()

    # ------------------------------------------------------------------ commands
    def check_forcing(self, a: float, b: float, stiffness: float) -> None:
        """Raise ``ValueError`` naming the bad value unless the command can be applied."""
        finite_number('forcing a', a)
        finite_number('forcing b', b)
        finite_number('forcing stiffness', stiffness)
        if stiffness < 0:
            raise ValueError(f'stiffness must be >= 0 N/m, got {stiffness!r}')

    def set_forcing(self, a: float, b: float, stiffness: float) -> None:
        """Apply a command (checked first: a bad one raises and changes nothing)."""
        self.check_forcing(a, b, stiffness)
        self.forcing_command = (float(a), float(b), float(stiffness))
        self.forcing = (self._harmonics if self._harmonics is not None
                        else Forcing.elliptic(a, b))
        self.spring_stiffness_n_m = self.stiffness_scale * float(stiffness)
        self._K = 2.0 * (self.spring_stiffness_n_m / self._stiffness_unit) / self._kappa
        if self._harmonics is not None:
            rows = [MeanRates(self.dimensionless(i), self.forcing, self._variant).table
                    for i in range(self.n)]
            self._table = RateTable(np.vstack([t.W for t in rows]),
                                    np.vstack([t.V for t in rows]))
        else:
            self._table = RateTable(*rate_coefficients(
                self.is_spring, self._eps, self._gamma, self._mu, self._K,
                float(a) / G_SCALE, float(b) / G_SCALE, self._variant))
        self._predictions = None
        if self.model == 'full':
            states = None if self._steppers is None else [s.y for s in self._steppers]
            self._full = [FullModel(self.dimensionless(i), self.forcing) for i in range(self.n)]
            if states is None:
                states = [m.initial_state(x, y, p) for m, x, y, p
                          in zip(self._full, self._x, self._y, self._phi)]
            self._steppers = [m.integrator(s, self.tau) for m, s in zip(self._full, states)]
            if getattr(self, 'noise', None) is not None:
                self._set_external(None)

    @property
    def _variant(self) -> str:
        return 'printed' if self.model == 'printed' else 'averaged'

    @property
    def _w(self) -> np.ndarray:
        """Shape ``(n, 5)``: the coefficients of each robot's rotation rate."""
        return self._table.W

    @property
    def _v(self) -> np.ndarray:
        """Shape ``(n, 5)``: the coefficients of each robot's velocity along sigma."""
        return self._table.V

    def dimensionless(self, i: int):
        """Robot ``i``'s :class:`~bd_ros.core.model.params.Dimensionless` under the current command."""
        r = self.robots[i].build
        if r.robot_type == 'spring':
            return r.dimensionless(stiffness_n_m=float(self.spring_stiffness_n_m[i]))
        return r.dimensionless()

    def set_poses(self, poses) -> None:
        """Place every robot: ``poses`` of shape ``(n, 3)`` rows ``(x_m, y_m, heading_rad)``
        (the full model restarts each at rest length there)."""
        poses = np.array(poses, dtype=float)
        if poses.shape != (self.n, 3):
            raise ValueError(f'poses must have shape ({self.n}, 3), got {poses.shape}')
        if not np.all(np.isfinite(poses)):
            i = int(np.nonzero(~np.all(np.isfinite(poses), axis=1))[0][0])
            raise ValueError(f'robot {self.names[i]}: pose must be finite, got '
                             f'{tuple(poses[i])}')
        self._x = poses[:, 0] / self.rest_length_m
        self._y = poses[:, 1] / self.rest_length_m
        self._phi = wrap_angle(poses[:, 2])
        if self._steppers is not None:
            for i in range(self.n):
                self._restart_full(i)

    def set_pose(self, i: int, x_m: float, y_m: float, heading_rad: float) -> None:
        """Place robot ``i`` (the full model restarts it at rest length there)."""
        for what, v in (('x', x_m), ('y', y_m), ('heading', heading_rad)):
            finite_number(f'robot {self.names[i]}: pose {what}', v)
        self._x[i] = x_m / self.rest_length_m[i]
        self._y[i] = y_m / self.rest_length_m[i]
        self._phi[i] = wrap_angle(heading_rad)
        if self._steppers is not None:
            self._restart_full(i)

    def _restart_full(self, i: int) -> None:
        m = self._full[i]
        self._steppers[i] = m.integrator(
            m.initial_state(self._x[i], self._y[i], self._phi[i]), self.tau)

    def reset(self) -> None:
        """Every robot back to its initial pose (the forcing is the caller's)."""
        self.set_poses(self.initial_poses)

    # ------------------------------------------------------------------ stepping
    def snapshot(self) -> tuple:
        """The integrated state of every robot (averaged and printed models): what
        :meth:`restore` puts back, so that a caller can integrate ahead and return."""
        if self.model == 'full':
            raise ValueError('the full model\'s state is not snapshotted')
        return (self._x.copy(), self._y.copy(), self._phi.copy(), self.tau)

    def restore(self, snapshot: tuple) -> None:
        """Back to a :meth:`snapshot` (the forcing and noise settings are not part of it)."""
        x, y, phi, self.tau = snapshot
        self._x, self._y, self._phi = x.copy(), y.copy(), phi.copy()

    def advance(self, dt_s: float) -> None:
        """Advance every robot by ``dt_s`` simulated seconds (``>= 0``)."""
        if not dt_s > 0.0:
            if dt_s == 0.0:
                return
            raise ValueError(f'dt_s must be >= 0, got {dt_s!r}')
        dtau = dt_s * self.omega_rad_s
        if self.model == 'full' and (self.noise.thermal or self.noise.drifting):
            self._advance_full_noisy(dtau)
        elif self.model == 'full':
            for i, s in enumerate(self._steppers):
                s.advance_to(self.tau + dtau)
                self._x[i], self._y[i], self._phi[i] = s.y[0], s.y[1], s.y[2]
        else:
            self._advance_averaged(dtau)
        self.tau += dtau

    def _set_external(self, forces) -> None:
        """Background velocity (if any) and per-robot sphere forces (rows, or None) on every
        full-model robot."""
        drift = self.noise.drifting
        for i, m in enumerate(self._full):
            m.set_external(tuple(self._background[i]) if drift or forces is not None else None,
                           None if forces is None else forces[i])

    def _segments(self, dtau: float):
        """``(thermal forces or None, end)`` pieces of the next ``dtau`` (full model): noise
        cells, or one piece."""
        if self._normals is None:
            yield None, self.tau + dtau
            return
        h = self.noise.step_s * self.omega_rad_s
        for j, end in grid_segments(self.tau, self.tau + dtau, h):
            yield self._normals.cell(j) * self._amplitudes, end

    def _pieces(self, dtau: float):
        """The averaged models' pieces of the next ``dtau``, as arrays, in chunks: durations
        ``(m,)`` and constant extra rates ``(m, n, 3)`` per piece and robot (background plus
        thermal term), the noise cells of :meth:`_segments` (the same cuts and values)."""
        bg = self._background
        end = self.tau + dtau
        if self._normals is None:
            extras = np.zeros((1, self.n, 3))
            extras[0, :, :2] = bg
            # ``dtau`` itself, not ``end - tau``: the step must not depend on the absolute
            # time it starts at (a schedule started a little later would round differently).
            yield np.array([dtau]), extras
            return
        h = self.noise.step_s * self.omega_rad_s
        js, dts = grid_pieces(self.tau, end, h)
        chunk = max(1, CHUNK_CELLS // self.n)       # as many robot-cells as a robot's chunk
        m = js.size
        if m == 0:
            return
        j0 = int(js[0])             # the cells of one tick are consecutive: js[k] = j0 + k
        for a in range(0, m, chunk):
            b = min(a + chunk, m)
            xi = self._normals.cells(j0 + a, j0 + b) * self._amplitudes
            xi[:, :, :2] += bg  # (bg_x + xi_x, bg_y + xi_y, xi_phi), as _segments' pieces
            yield dts[a:b], xi

    def _advance_averaged(self, dtau: float) -> None:
        """Every robot through the pieces of the next ``dtau`` (one, or its noise cells) by
        the one RK4 (:meth:`~bd_ros.core.model.averaged.RateTable.advance`)."""
        for dts, extras in self._pieces(dtau):
            self._x, self._y, self._phi = self._table.advance(self._x, self._y, self._phi,
                                                              dts, extras, _MAX_TURN)

    def _advance_full_noisy(self, dtau: float) -> None:
        for xi, end in self._segments(dtau):
            self._set_external(np.zeros((self.n, 4)) if xi is None else xi)
            for s in self._steppers:
                s.advance_to(end)
        self._set_external(None)
        for i, s in enumerate(self._steppers):
            self._x[i], self._y[i], self._phi[i] = s.y[0], s.y[1], s.y[2]

    # ------------------------------------------------------------------ outputs
    @property
    def time_s(self) -> float:
        return self.tau / self.omega_rad_s

    @property
    def poses(self) -> np.ndarray:
        """Shape ``(n, 3)``: ``x_m, y_m`` of each centre of reaction and the heading in
        ``(-pi, pi]``."""
        L = self.rest_length_m
        return np.column_stack([self._x * L, self._y * L, wrap_angle(self._phi)])

    @property
    def continuous_headings(self) -> np.ndarray:
        """Shape ``(n,)``: the headings [rad] not wrapped, continuous since each robot was last
        placed (their change is the total turn)."""
        return self._phi.copy()

    def _rates_dimless(self):
        if self.model == 'full':
            r = np.array([m.rates(self.tau, s.y)[:3] for m, s in zip(self._full,
                                                                      self._steppers)])
            return r[:, 0], r[:, 1], r[:, 2]
        vx, vy, w = self._table.rates(self._phi)
        return vx + self._background[:, 0], vy + self._background[:, 1], w

    @property
    def velocities(self) -> np.ndarray:
        """Shape ``(n, 3)``: world-frame ``vx_m_s, vy_m_s, yaw_rate_rad_s`` (mean rates of the
        averaged models, instantaneous ones of the full model)."""
        vx, vy, w = self._rates_dimless()
        V = self.velocity_scale_m_s
        return np.column_stack([vx * V, vy * V, w * self.omega_rad_s])

    @property
    def body_twists(self) -> np.ndarray:
        """Shape ``(n, 3)``: ``v_axis, v_sigma, yaw_rate`` in each robot's base_link."""
        v = self.velocities
        c, s = np.cos(self._phi), np.sin(self._phi)
        return np.column_stack([v[:, 0] * c + v[:, 1] * s, -v[:, 0] * s + v[:, 1] * c,
                                v[:, 2]])

    @property
    def lengths_m(self) -> np.ndarray:
        """Shape ``(n,)``: current distance between each robot's sphere centres."""
        L = self.rest_length_m
        if self.model != 'full':
            return L.copy()
        out = np.empty(self.n)
        lt = float(self.forcing.lt_value(self.tau))
        for i, s in enumerate(self._steppers):
            if self.is_spring[i]:
                out[i] = s.y[3] * L[i]
            else:
                out[i] = (1.0 + self._eps[i] * lt) * L[i]
        return out

    def sphere_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions [m] of spheres 1 and 2 (eq. notations), each shape ``(n, 2)``."""
        p = self.poses
        l = self.lengths_m
        n = np.column_stack([np.cos(p[:, 2]), np.sin(p[:, 2])])
        c = p[:, :2]
        return (c + (self._R2 / 2 * l)[:, None] * n, c - (self._R1 / 2 * l)[:, None] * n)

    def predictions(self) -> list[Prediction]:
        """Per robot: regime, rectilinear states (SI) and validity problems for the current
        forcing (computed once per command)."""
        if self._predictions is None:
            out = []
            variant = 'printed' if self.model == 'printed' else 'averaged'
            for i in range(self.n):
                p = self.dimensionless(i)
                rates = MeanRates(p, self.forcing, variant)
                states = tuple(s.in_si(self.velocity_scale_m_s[i], 1.0 / self.omega_rad_s)
                               for s in rates.rectilinear_states())
                out.append(Prediction(motion_regime(rates, states), states,
                                      tuple(p.validity_problems(self.forcing.g_max))))
            self._predictions = out
        return self._predictions

    def predicted_motion(self) -> CellPrediction:
        """Regime and first stable rectilinear state of every robot, from the closed forms of
        the rates (docs/cell.md section 1: ``c0 + b1 sin phi`` for a rod, ``c0 + b2 sin 2phi``
        for a spring), for all robots at once. :meth:`predictions` gives the same from the
        general computation, robot by robot."""
        w, spring = self._w, self.is_spring
        coef = np.where(spring, w[:, 4], w[:, 2])          # b2 (spring) or b1 (rod)
        with np.errstate(divide='ignore', invalid='ignore'):
            s = -w[:, 0] / coef
        has = (coef != 0) & (np.abs(s) <= 1)
        base = np.arcsin(np.clip(np.where(has, s, 0.0), -1, 1))
        # Candidate roots: spring 2phi in {asin s, pi - asin s}, phi and phi + pi; rod phi in
        # {asin s, pi - asin s} (the last two columns repeat the first two).
        two = np.column_stack([base, np.pi - base])
        cand = np.where(spring[:, None], np.column_stack([two / 2, two / 2 + np.pi]),
                        np.column_stack([two, two]))
        cand = wrap_angle(cand)
        mult = np.where(spring, 2.0, 1.0)[:, None]
        slope = coef[:, None] * mult * np.cos(mult * cand)
        stable = has[:, None] & (slope < 0)
        key = np.where(stable, cand, np.inf)
        pick = np.argmin(key, axis=1)
        rows = np.arange(self.n)
        any_stable = stable[rows, pick]
        phi = np.where(any_stable, cand[rows, pick], np.nan)
        cs, sn = np.cos(phi), np.sin(phi)
        vs = trig_py(*self._v.T, cs, sn)
        V = self.velocity_scale_m_s
        regime = np.where(~self._table.moving, 'still',
                          np.where(any_stable, 'straight', 'rotating'))
        with np.errstate(divide='ignore'):
            tc = 1.0 / np.abs(slope[rows, pick]) / self.omega_rad_s
        return CellPrediction(
            regime=regime, stable_heading_rad=phi, speed_m_s=np.abs(vs) * V,
            course_rad=np.where(any_stable, np.arctan2(vs * cs, -vs * sn), np.nan),
            time_constant_s=np.where(any_stable, tc, np.nan))

    def close_pairs(self) -> list[tuple[int, int, float]]:
        """Pairs ``(i, j, distance_m)``, ``i < j``, whose centres of reaction are closer than
        the larger of their rest lengths: there the dilute-cell assumption (no interaction)
        fails. Sorted by distance."""
        return overlapping_pairs(self.poses[:, :2], self.rest_length_m)
