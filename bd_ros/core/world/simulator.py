"""One robot stepped in SI time: the engine behind the dynamics node and ``bd-sim``.

Holds the physical robot, the current forcing command ``(a, b, third)`` (``third`` is the spring
stiffness in N/m, or the rod amplitude in m for the rod robot) and the state. The robot is a
fluid cell of one (:class:`~bd_ros.core.world.cell.Cell`): the cell's one stepper advances it,
with the chosen model:

* ``averaged`` / ``printed``: the mean state ``(X, phi)`` with the exact averaged rates,
  sub-stepped RK4 (accurate however long a tick is); with thermal noise or a background flow,
  all the noise cells of a tick in one compiled call;
* ``full``: the full equations with DOP853, resolving every forcing period; the pose then shows
  the fast oscillation.

What the single robot adds to its cell of one: the rod robot's third forcing value is its rod
amplitude (a cell's rods keep their own), a general periodic forcing (``harmonics``), the noise
stream of its choice (``robot_index``) and the single robot's interface (scalar pose, velocity,
one :class:`Prediction`).

The forcing phase follows absolute simulated time, so a command changes amplitudes without a
jump in phase.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..model.angles import wrap_angle
from ..model.averaged import MeanRates
from ..model.forcing import Forcing
from ..model.noise import NoiseSettings
from ..model.params import Dimensionless, RobotParams, finite_number
from .cell import CHUNK_CELLS, MODELS, Cell, CellRobot, Prediction

__all__ = ['MODELS', 'Simulator', 'Prediction', 'mean_rates_si', 'CHUNK_CELLS']


class Simulator:
    """A robot, its forcing and its state, advanced in SI time.

    Parameters
    ----------
    robot : RobotParams
    model : {'averaged', 'printed', 'full'}
    forcing : tuple (a, b, third)
        ``a``, ``b`` in m/s^2 for ``g = (-a sin wt, b cos wt)``; ``third`` is the stiffness
        [N/m] (spring) or rod amplitude [m] (rod). ``None`` takes the robot's own value.
    pose : tuple (x_m, y_m, heading_rad)
        Where it starts (and returns to on :meth:`reset`).
    harmonics : Forcing, optional
        A general periodic forcing (dimensionless harmonics, amplitudes in m/s^2) used instead
        of the elliptic ``(a, b)``; commands then only change ``third``.
    noise : NoiseSettings, optional
        Thermal noise and background drift (default: none, the deterministic model).
    robot_index : int
        Which robot's noise stream this robot draws (robot ``i`` of a
        :class:`~bd_ros.core.world.cell.Cell` draws stream ``i``).

    The state lives in :attr:`cell`, a :class:`~bd_ros.core.world.cell.Cell` of this one
    robot: robot 0 of the cell is this robot, step for step.
    """

    #: The single robot's name in its cell.
    NAME = 'robot'

    def __init__(self, robot: RobotParams, model: str = 'averaged',
                 forcing: tuple[float, float, float | None] = (0.0, 0.0, None),
                 pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 harmonics: Forcing | None = None, noise: NoiseSettings | None = None,
                 robot_index: int = 0):
        if model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
        self.robot, self.model = robot, model
        self._harmonics = harmonics
        self._checked = None                # (command, result) of the last check_forcing
        self.robot_index = int(robot_index)
        pose = self._check_pose(pose)
        a, b, third = forcing
        third = self._default_third() if third is None else third
        self.params, self.forcing = self.check_forcing(a, b, third)
        self.cell = Cell([CellRobot(self.NAME, self._build(third), 1.0, pose)], model,
                         (a, b, third), NoiseSettings() if noise is None else noise,
                         harmonics=harmonics, streams=(self.robot_index,))

    def set_noise(self, noise: NoiseSettings) -> None:
        """Thermal noise and background drift from now on (the noise stays a function of
        the seed, the robot index and simulated time)."""
        self.cell.set_noise(noise)

    @property
    def noise(self) -> NoiseSettings:
        return self.cell.noise

    # ------------------------------------------------------------------ commands
    def _default_third(self) -> float:
        r = self.robot
        return r.stiffness_n_m if r.robot_type == 'spring' else r.rod_amplitude_m

    def _build(self, third: float) -> RobotParams:
        """The cell's build of the robot under the command's ``third``: a rod robot's
        amplitude is the command's."""
        if self.robot.robot_type == 'spring' or third == self.robot.rod_amplitude_m:
            return self.robot
        return replace(self.robot, rod_amplitude_m=float(third))

    def check_forcing(self, a: float, b: float, third: float) -> tuple[Dimensionless, Forcing]:
        """Validate a command; return the dimensionless robot and forcing it implies.

        Raises ``ValueError`` naming the bad value; nothing changes. The last command checked
        is remembered, so that applying it next (:meth:`set_forcing`) does not redo the work.
        """
        key = tuple((type(v), v) for v in (a, b, third))   # True is not 1 here
        if self._checked is not None and self._checked[0] == key:
            return self._checked[1]
        for name, v in (('a', a), ('b', b), ('stiffness' if self.robot.robot_type == 'spring'
                                            else 'rod amplitude', third)):
            finite_number(f'forcing {name}', v)
        if self.robot.robot_type == 'spring':
            if third < 0:
                raise ValueError(f'stiffness must be >= 0 N/m, got {third!r}')
            p = self.robot.dimensionless(stiffness_n_m=third)
        else:
            if third <= 0:
                raise ValueError(f'rod amplitude must be > 0 m, got {third!r}')
            gap = self.robot.rest_length_m - self.robot.radius1_m - self.robot.radius2_m
            if third >= gap:
                raise ValueError(f'rod amplitude must be below the gap between the spheres '
                                 f'({gap:.3g} m), got {third!r}')
            p = self.robot.dimensionless(rod_amplitude_m=third)
        f = self._harmonics if self._harmonics is not None else Forcing.elliptic(a, b)
        self._checked = (key, (p, f))
        return p, f

    def set_forcing(self, a: float, b: float, third: float) -> None:
        """Apply a forcing command (validated first: a bad one raises and changes nothing)."""
        p, f = self.check_forcing(a, b, third)
        build = self._build(third)
        if build != self.cell.robots[0].build:
            self.cell._set_build(0, build)      # a rod's amplitude is the command's
        self.cell.set_forcing(a, b, third)
        self.params, self.forcing = p, f

    @property
    def forcing_command(self) -> tuple[float, float, float]:
        """The command in force, ``(a, b, third)``."""
        return self.cell.forcing_command

    @staticmethod
    def _check_pose(pose) -> tuple[float, float, float]:
        if len(pose) != 3:
            raise ValueError('pose must be (x_m, y_m, heading_rad)')
        x, y, heading = (finite_number(f'pose {name}', v)
                         for name, v in zip(('x', 'y', 'heading'), pose))
        return x, y, heading

    def set_pose(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """Place the robot (the full model restarts at rest length there)."""
        self.cell.set_pose(0, *self._check_pose((x_m, y_m, heading_rad)))

    def set_poses(self, poses) -> None:
        """:meth:`set_pose` from a ``(1, 3)`` array, as a cell's ``set_poses``."""
        poses = np.asarray(poses, dtype=float)
        if poses.shape != (1, 3):
            raise ValueError(f'poses must have shape (1, 3), got {poses.shape}')
        self.set_pose(*poses[0])

    def reset(self) -> None:
        """Back to the pose the robot started at (the forcing is the caller's)."""
        self.cell.reset()

    # ------------------------------------------------------------------ stepping
    def snapshot(self) -> tuple:
        """The integrated state (averaged and printed models): what :meth:`restore` puts
        back, so that a caller can integrate ahead and return."""
        return self.cell.snapshot()

    def restore(self, snapshot: tuple) -> None:
        """Back to a :meth:`snapshot` (the forcing and noise settings are not part of it)."""
        self.cell.restore(snapshot)

    def advance(self, dt_s: float) -> None:
        """Advance by ``dt_s`` simulated seconds (``>= 0``)."""
        self.cell.advance(dt_s)

    @property
    def tau(self) -> float:
        """Dimensionless time ``omega t``."""
        return self.cell.tau

    @tau.setter
    def tau(self, value: float) -> None:
        self.cell.tau = value

    # The dimensionless state (for tests and diagnostics): the cell's robot 0.
    @property
    def _x(self) -> float:
        return float(self.cell._x[0])

    @property
    def _y(self) -> float:
        return float(self.cell._y[0])

    @property
    def _phi(self) -> float:
        return float(self.cell._phi[0])

    @property
    def _background(self) -> tuple[float, float]:
        return float(self.cell._background[0, 0]), float(self.cell._background[0, 1])

    @property
    def _amplitudes(self) -> np.ndarray:
        return self.cell._amplitudes[0]

    @property
    def _rates(self) -> MeanRates:
        """The averaged rates of the current command, robot by robot's general computation."""
        return MeanRates(self.params, self.forcing,
                         'printed' if self.model == 'printed' else 'averaged')

    # ------------------------------------------------------------------ outputs
    @property
    def n(self) -> int:
        """One robot (a cell's ``n``)."""
        return 1

    @property
    def time_s(self) -> float:
        return self.cell.time_s

    @property
    def pose(self) -> tuple[float, float, float]:
        """``(x_m, y_m, heading_rad)``: centre of reaction and axis angle in ``(-pi, pi]`` (the
        cell's ``poses[0]``, computed on scalars: the same operations, less overhead)."""
        c = self.cell
        L = c.rest_length_m[0]
        return float(c._x[0] * L), float(c._y[0] * L), wrap_angle(c._phi[0])

    @property
    def poses(self) -> np.ndarray:
        """Shape ``(1, 3)``: :attr:`pose` as a cell's ``poses``."""
        return self.cell.poses

    @property
    def velocity(self) -> tuple[float, float, float]:
        """World-frame ``(vx_m_s, vy_m_s, yaw_rate_rad_s)``: mean rates (averaged models) or
        instantaneous ones (full model)."""
        c = self.cell
        if self.model == 'full':
            vx, vy, w = c.velocities[0]
            return float(vx), float(vy), float(w)
        # The cell's velocities[0] on scalars (the same operations, less overhead).
        vx, vy, w = c._table.rates_of(0, c._phi[0])
        V, bg = c.velocity_scale_m_s[0], c._background[0]
        return float((vx + bg[0]) * V), float((vy + bg[1]) * V), float(w * c.omega_rad_s)

    @property
    def body_twist(self) -> tuple[float, float, float]:
        """``(v_axis, v_sigma, yaw_rate)``: velocity in base_link (x along n, y along sigma)."""
        vx, vy, w = self.velocity
        phi = self._phi
        c, s = math.cos(phi), math.sin(phi)
        return vx * c + vy * s, -vx * s + vy * c, w

    @property
    def length_m(self) -> float:
        """Current distance between the sphere centres."""
        return float(self.cell.lengths_m[0])

    def sphere_centres(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """World positions [m] of sphere 1 and sphere 2 (eq. notations)."""
        s1, s2 = self.cell.sphere_centres()
        return (float(s1[0, 0]), float(s1[0, 1])), (float(s2[0, 0]), float(s2[0, 1]))

    def prediction(self) -> Prediction:
        """Regime, rectilinear states (SI) and validity problems for the current forcing."""
        return self.cell.predictions()[0]


def mean_rates_si(robot: RobotParams, p: Dimensionless, f: Forcing, heading: float,
                  variant: str = 'averaged') -> tuple[float, float, float]:
    """Averaged ``(vx, vy, yaw_rate)`` in SI at ``heading``."""
    r = MeanRates(p, f, variant).rhs(heading)
    V, om = robot.velocity_scale_m_s, robot.omega_rad_s
    return float(r[0]) * V, float(r[1]) * V, float(r[2]) * om

