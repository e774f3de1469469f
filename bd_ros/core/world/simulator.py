"""One robot stepped in SI time: the engine behind the dynamics node and ``bd-sim``.

Holds the physical robot, the current forcing command ``(a, b, third)`` (``third`` is the spring
stiffness in N/m, or the rod amplitude in m for the rod robot) and the state, and advances it
with the chosen model:

* ``averaged`` / ``printed``: the mean state ``(X, phi)`` with the exact :class:`MeanRates`,
  sub-stepped RK4 (accurate however long a tick is); with thermal noise or a background flow,
  all the noise cells of a tick in one compiled call (:meth:`MeanRates.step_pieces`);
* ``full``: the full equations with DOP853, resolving every forcing period; the pose then shows
  the fast oscillation.

The forcing phase follows absolute simulated time, so a command changes amplitudes without a
jump in phase.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model._kernels import grid_pieces
from ..model.angles import wrap_angle
from ..model.averaged import VARIANTS, MeanRates, RectilinearState, motion_regime
from ..model.forcing import Forcing
from ..model.full import FullModel
from ..model.noise import (GridNormals, NoiseSettings, averaged_amplitudes, grid_segments,
                    sphere_force_amplitudes)
from ..model.params import Dimensionless, RobotParams, finite_number

__all__ = ['MODELS', 'Simulator', 'Prediction', 'mean_rates_si']

#: The models a simulation can run: the averaged variants and the full equations.
MODELS = VARIANTS + ('full',)
#: Most noise cells per robot handed to the compiled kernel at once (a long tick on a fine
#: grid goes in chunks, so its normals need not all be held at once).
CHUNK_CELLS = 4096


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
    harmonics : Forcing, optional
        A general periodic forcing (dimensionless harmonics, amplitudes in m/s^2) used instead
        of the elliptic ``(a, b)``; commands then only change ``third``.
    noise : NoiseSettings, optional
        Thermal noise and background drift (default: none, the deterministic model).
    robot_index : int
        Which robot's noise stream this robot draws (robot ``i`` of a
        :class:`~bd_ros.core.world.cell.Cell` draws stream ``i``).
    """

    def __init__(self, robot: RobotParams, model: str = 'averaged',
                 forcing: tuple[float, float, float | None] = (0.0, 0.0, None),
                 pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 harmonics: Forcing | None = None, noise: NoiseSettings | None = None,
                 robot_index: int = 0):
        if model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
        self.robot, self.model = robot, model
        self._harmonics = harmonics
        self.tau = 0.0                      # dimensionless time omega * t
        self._L = robot.rest_length_m
        self._checked = None                # (command, result) of the last check_forcing
        self._set_pose_dimless(*self._check_pose(pose))
        a, b, third = forcing
        self.set_forcing(a, b, self._default_third() if third is None else third)
        self.robot_index = int(robot_index)
        self.set_noise(NoiseSettings() if noise is None else noise)

    def set_noise(self, noise: NoiseSettings) -> None:
        """Thermal noise and background drift from now on (the noise stays a function of
        the seed, the robot index and simulated time)."""
        self.noise = noise
        V = self.robot.velocity_scale_m_s
        self._background = (noise.background_velocity_m_s[0] / V,
                            noise.background_velocity_m_s[1] / V)
        if noise.thermal:
            width = 4 if self.model == 'full' else 3
            if (getattr(self, '_normals', None) is None or self._normals.seed != noise.seed
                    or self._normals.width != width):
                self._normals = GridNormals(noise.seed, [self.robot_index], width)
            self._amplitudes = (sphere_force_amplitudes(self.robot, noise)
                                if self.model == 'full' else averaged_amplitudes(self.robot,
                                                                                 noise))
        else:
            self._normals = None
        if self.model == 'full':
            self._full.set_external(self._background if noise.drifting else None)

    # ------------------------------------------------------------------ commands
    def _default_third(self) -> float:
        r = self.robot
        return r.stiffness_n_m if r.robot_type == 'spring' else r.rod_amplitude_m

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
        self.forcing_command = (float(a), float(b), float(third))
        self.params, self.forcing = p, f
        self._rates = MeanRates(p, f, 'printed' if self.model == 'printed' else 'averaged')
        if self.model == 'full':
            state = self._full_state() if hasattr(self, '_full') else None
            self._full = FullModel(p, f)
            if getattr(self, 'noise', None) is not None and self.noise.drifting:
                self._full.set_external(self._background)
            if state is None:
                state = self._full.initial_state(self._x, self._y, self._phi)
            self._integrator = self._full.integrator(state, self.tau)

    @staticmethod
    def _check_pose(pose) -> tuple[float, float, float]:
        if len(pose) != 3:
            raise ValueError('pose must be (x_m, y_m, heading_rad)')
        x, y, heading = (finite_number(f'pose {name}', v)
                         for name, v in zip(('x', 'y', 'heading'), pose))
        return x, y, heading

    def _set_pose_dimless(self, x_m: float, y_m: float, heading: float) -> None:
        self._x, self._y = x_m / self._L, y_m / self._L
        self._phi = wrap_angle(heading)

    def set_pose(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """Place the robot (the full model restarts at rest length there)."""
        self._set_pose_dimless(*self._check_pose((x_m, y_m, heading_rad)))
        if self.model == 'full':
            state = self._full.initial_state(self._x, self._y, self._phi)
            self._integrator = self._full.integrator(state, self.tau)

    # ------------------------------------------------------------------ stepping
    def _full_state(self) -> list[float]:
        return list(self._integrator.y)

    def snapshot(self) -> tuple:
        """The integrated state (averaged and printed models): what :meth:`restore` puts
        back, so that a caller can integrate ahead and return."""
        if self.model == 'full':
            raise ValueError('the full model\'s state is not snapshotted')
        return (self._x, self._y, self._phi, self.tau)

    def restore(self, snapshot: tuple) -> None:
        """Back to a :meth:`snapshot` (the forcing and noise settings are not part of it)."""
        self._x, self._y, self._phi, self.tau = snapshot

    def advance(self, dt_s: float) -> None:
        """Advance by ``dt_s`` simulated seconds (``>= 0``)."""
        if not dt_s > 0.0:
            if dt_s == 0.0:
                return
            raise ValueError(f'dt_s must be >= 0, got {dt_s!r}')
        dtau = dt_s * self.robot.omega_rad_s
        if self.noise.thermal or self.noise.drifting:
            self._advance_noisy(dtau)
        elif self.model == 'full':
            r = self._integrator
            r.advance_to(self.tau + dtau)
            self._x, self._y = float(r.y[0]), float(r.y[1])
            # The heading stays continuous, as in the averaged models; only what is reported
            # is wrapped.
            self._phi = float(r.y[2])
        else:
            self._x, self._y, self._phi = self._rates.step(self._x, self._y, self._phi, dtau)
        self.tau += dtau

    def _segments(self, dtau: float):
        """``(normals or None, end)`` pieces of the next ``dtau``: noise cells, or one piece."""
        if self._normals is None:
            yield None, self.tau + dtau
            return
        h = self.noise.step_s * self.robot.omega_rad_s
        for j, end in grid_segments(self.tau, self.tau + dtau, h):
            yield self._normals.cell(j)[0] * self._amplitudes, end

    def _advance_noisy(self, dtau: float) -> None:
        if self.model == 'full':
            ux, uy = self._background
            r = self._integrator
            for xi, end in self._segments(dtau):
                self._full.set_external((ux, uy), xi)
                r.advance_to(end)
            self._full.set_external((ux, uy) if self.noise.drifting else None)
            self._x, self._y, self._phi = float(r.y[0]), float(r.y[1]), float(r.y[2])
        else:
            x, y, phi = self._x, self._y, self._phi
            for dts, extras in self._pieces(dtau):
                x, y, phi = self._rates.step_pieces(x, y, phi, dts, extras)
            self._x, self._y, self._phi = x, y, phi

    def _pieces(self, dtau: float):
        """The averaged models' pieces of the next ``dtau``, as arrays, in chunks of at most
        :data:`CHUNK_CELLS`: durations ``(m,)`` and constant extra rates ``(m, 3)`` (background
        plus thermal term), the noise cells of :meth:`_segments` (the same cuts and values)."""
        ux, uy = self._background
        end = self.tau + dtau
        if self._normals is None:
            yield np.array([end - self.tau]), np.array([[ux, uy, 0.0]])
            return
        h = self.noise.step_s * self.robot.omega_rad_s
        js, dts = grid_pieces(self.tau, end, h)
        m = js.size
        if m == 0:
            return
        j0 = int(js[0])             # the cells of one tick are consecutive: js[k] = j0 + k
        bg = np.array(self._background)
        for a in range(0, m, CHUNK_CELLS):
            b = min(a + CHUNK_CELLS, m)
            xi = self._normals.cells(j0 + a, j0 + b)[:, 0] * self._amplitudes
            xi[:, :2] += bg     # (ux + xi_x, uy + xi_y, xi_phi), as _segments' pieces
            yield (dts if b - a == m else dts[a:b]), xi

    # ------------------------------------------------------------------ outputs
    @property
    def time_s(self) -> float:
        return self.tau / self.robot.omega_rad_s

    @property
    def pose(self) -> tuple[float, float, float]:
        """``(x_m, y_m, heading_rad)``: centre of reaction and axis angle in ``(-pi, pi]``."""
        return self._x * self._L, self._y * self._L, wrap_angle(self._phi)

    def _rates_dimless(self) -> tuple[float, float, float]:
        if self.model == 'full':
            r = self._full.rates(self.tau, self._full_state())
            return r[0], r[1], r[2]
        vx, vy, w = self._rates.rhs(self._phi)
        ux, uy = self._background
        return vx + ux, vy + uy, w

    @property
    def velocity(self) -> tuple[float, float, float]:
        """World-frame ``(vx_m_s, vy_m_s, yaw_rate_rad_s)``: mean rates (averaged models) or
        instantaneous ones (full model)."""
        vx, vy, w = self._rates_dimless()
        V, om = self.robot.velocity_scale_m_s, self.robot.omega_rad_s
        return vx * V, vy * V, w * om

    @property
    def body_twist(self) -> tuple[float, float, float]:
        """``(v_axis, v_sigma, yaw_rate)``: velocity in base_link (x along n, y along sigma)."""
        vx, vy, w = self.velocity
        c, s = math.cos(self._phi), math.sin(self._phi)
        return vx * c + vy * s, -vx * s + vy * c, w

    @property
    def length_m(self) -> float:
        """Current distance between the sphere centres."""
        if self.model == 'full':
            if self.params.robot_type == 'spring':
                return float(self._integrator.y[3]) * self._L
            return (1.0 + self.params.eps * float(self.forcing.lt_value(self.tau))) * self._L
        return self._L

    def sphere_centres(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """World positions [m] of sphere 1 and sphere 2 (eq. notations)."""
        x, y, phi = self.pose
        l = self.length_m
        r1, r2 = self.params.R2 / 2, self.params.R1 / 2
        c, s = math.cos(phi), math.sin(phi)
        return (x + r1 * l * c, y + r1 * l * s), (x - r2 * l * c, y - r2 * l * s)

    def prediction(self) -> Prediction:
        """Regime, rectilinear states (SI) and validity problems for the current forcing."""
        rates = self._rates
        V, om = self.robot.velocity_scale_m_s, self.robot.omega_rad_s
        states = tuple(s.in_si(V, 1.0 / om) for s in rates.rectilinear_states())
        regime = motion_regime(rates, states)
        problems = tuple(self.params.validity_problems(self.forcing.g_max))
        return Prediction(regime, states, problems)


def mean_rates_si(robot: RobotParams, p: Dimensionless, f: Forcing, heading: float,
                  variant: str = 'averaged') -> tuple[float, float, float]:
    """Averaged ``(vx, vy, yaw_rate)`` in SI at ``heading``."""
    r = MeanRates(p, f, variant).rhs(heading)
    V, om = robot.velocity_scale_m_s, robot.omega_rad_s
    return float(r[0]) * V, float(r[1]) * V, float(r[2]) * om

