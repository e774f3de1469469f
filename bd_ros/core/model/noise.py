"""Thermal noise on a fixed time grid, a background drift, and the diffusion diagnostics.

The noise is reproducible: the standard normals of grid cell ``j`` (simulated time
``[j h, (j + 1) h)``, ``h = noise_step_s``) of robot ``i`` are a function of the seed, ``i``
and ``j`` only, drawn from a counter-based generator (numpy's Philox, key ``(seed, stream and
robot)``, the block of cells holding ``j`` as counter). They never depend on how the caller
splits simulated time into ticks.

Within a cell the thermal term is constant (docs/noise.md section 3): the deterministic
integrators (RK4 of the averaged model, DOP853 of the full one) integrate it exactly however a
tick cuts the cell, and the trajectory converges to the stochastic differential equation as
``h`` shrinks (the increment of the noise over a cell is exactly a Brownian increment).

* Averaged model: the centre of reaction gets a velocity ``sqrt(2 D_t / h) xi`` per component,
  the heading a rate ``sqrt(2 D_r / h) xi`` (physics.md section 7; docs/noise.md section 2).
* Full model: sphere ``i`` gets the force ``sqrt(2 kT 6 pi eta R_i / h) xi`` per component
  (docs/noise.md section 1), applied through the drag law of the spheres without their
  hydrodynamic interaction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._kernels import grid_cut_py
from .params import RobotParams, finite_number

__all__ = ['BOLTZMANN_J_K', 'DEFAULT_NOISE_STEP_S', 'NOISE_STREAM', 'TRACKER_STREAM',
           'NoiseSettings', 'GridNormals', 'grid_segments', 'diffusion_coefficients',
           'NoiseDiagnostics', 'noise_diagnostics', 'averaged_amplitudes',
           'sphere_force_amplitudes', 'noise_step_problem']

#: Boltzmann constant [J/K] (exact, SI 2019).
BOLTZMANN_J_K = 1.380649e-23
#: Default noise grid step [s]: well below the time constants of the shipped robot (its spring
#: relaxes in about 18 ms, it turns in tens of seconds).
DEFAULT_NOISE_STEP_S = 1e-3
#: Streams of the generator: the thermal noise and the tracked-pose sensor draw from disjoint
#: keys, so switching the tracker on does not change the trajectory.
NOISE_STREAM, TRACKER_STREAM = 0, 1
#: Grid cells drawn at once per robot (one generator per block).
_BLOCK = 128


@dataclass(frozen=True)
class NoiseSettings:
    """Thermal noise and background drift of a simulation.

    Attributes
    ----------
    temperature_k : float
        Temperature [K]; 0 switches the thermal noise off (exactly the deterministic model).
    seed : int
        Seed of the noise (``>= 0``).
    step_s : float
        Noise grid step [s] (``> 0``).
    background_velocity_m_s : tuple (vx, vy)
        Velocity of the fluid [m/s], added to every robot.
    """

    temperature_k: float = 0.0
    seed: int = 0
    step_s: float = DEFAULT_NOISE_STEP_S
    background_velocity_m_s: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        t = finite_number('temperature_k', self.temperature_k)
        if t < 0:
            raise ValueError(f'temperature_k must be >= 0 K, got {self.temperature_k!r}')
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise ValueError(f'noise_seed must be an integer >= 0, got {self.seed!r}')
        h = finite_number('noise_step_s', self.step_s)
        if h <= 0:
            raise ValueError(f'noise_step_s must be > 0 s, got {self.step_s!r}')
        v = tuple(self.background_velocity_m_s)
        if len(v) != 2:
            raise ValueError(f'background_velocity_m_s must be [vx, vy], got {v!r}')
        for what, c in zip(('vx', 'vy'), v):
            finite_number(f'background_velocity_m_s {what}', c)
        object.__setattr__(self, 'background_velocity_m_s', (float(v[0]), float(v[1])))

    @property
    def thermal(self) -> bool:
        """True when the thermal noise is on."""
        return self.temperature_k > 0.0

    @property
    def drifting(self) -> bool:
        """True when the background velocity is not zero."""
        return any(c != 0.0 for c in self.background_velocity_m_s)


class GridNormals:
    """Standard normals per robot and grid cell, reproducible from ``(seed, stream, robot)``.

    Parameters
    ----------
    seed : int
    robots : sequence of int
        Robot indices (a single robot is index 0; robot ``i`` of a cell is index ``i``).
    width : int
        Normals per cell and robot.
    stream : int
        :data:`NOISE_STREAM` or :data:`TRACKER_STREAM`.
    """

    def __init__(self, seed: int, robots, width: int, stream: int = NOISE_STREAM):
        self.seed, self.width, self.stream = int(seed), int(width), int(stream)
        self.robots = np.asarray(robots, dtype=np.uint64).ravel()
        self._block_index = None
        self._block = None
        # One generator per robot, its state set to the start of each block drawn: the draws
        # of a freshly made Philox(key, counter [0, b, 0, 0]), without the cost of making one.
        self._keys = [np.array([self.seed, (self.stream << 32) | int(r)], dtype=np.uint64)
                      for r in self.robots]
        self._bits = [np.random.Philox(key=k) for k in self._keys]
        self._generators = [np.random.Generator(b) for b in self._bits]

    def _draw_block(self, b: int) -> np.ndarray:
        out = np.empty((_BLOCK, self.robots.size, self.width))
        for k, (key, bits, gen) in enumerate(zip(self._keys, self._bits, self._generators)):
            # The block number is the second counter word; draws advance the first. No
            # buffered bits: the state of a new generator.
            bits.state = {'bit_generator': 'Philox',
                          'state': {'counter': np.array([0, b, 0, 0], dtype=np.uint64),
                                    'key': key},
                          'buffer': np.zeros(4, dtype=np.uint64), 'buffer_pos': 4,
                          'has_uint32': 0, 'uinteger': 0}
            out[:, k, :] = gen.standard_normal((_BLOCK, self.width))
        return out

    def _get_block(self, b: int) -> np.ndarray:
        if b != self._block_index:
            self._block, self._block_index = self._draw_block(b), b
        return self._block

    def cell(self, j: int) -> np.ndarray:
        """Shape ``(n_robots, width)``: the normals of grid cell ``j >= 0``."""
        b, r = divmod(int(j), _BLOCK)
        return self._get_block(b)[r]

    def cells(self, j0: int, j1: int) -> np.ndarray:
        """Shape ``(j1 - j0, n_robots, width)``: the normals of the grid cells ``j0 .. j1 - 1``
        (``0 <= j0 <= j1``), row ``j - j0`` equal to :meth:`cell` ``(j)``. Do not modify it (it
        may be a view of the cached block)."""
        j0, j1 = int(j0), int(j1)
        if j1 <= j0:
            return np.empty((0, self.robots.size, self.width))
        b0, b1 = j0 // _BLOCK, (j1 - 1) // _BLOCK
        if b0 == b1:
            return self._get_block(b0)[j0 - b0 * _BLOCK:j1 - b0 * _BLOCK]
        parts = []
        for b in range(b0, b1 + 1):
            lo = max(j0, b * _BLOCK) - b * _BLOCK
            hi = min(j1, (b + 1) * _BLOCK) - b * _BLOCK
            parts.append(self._get_block(b)[lo:hi])
        return np.concatenate(parts)


def grid_segments(t0: float, t1: float, h: float):
    """The pieces of ``[t0, t1]`` cut at the grid ``j h``: pairs ``(j, end)``, in order.

    A time within ``1e-9 h`` of a grid point counts as on it (accumulated tick times are not
    exact multiples of ``h``): the rule of :func:`~bd_ros.core.model._kernels.grid_cut`.
    """
    t = t0
    while t1 - t > 1e-9 * h:
        j, end = grid_cut_py(t, t1, h)
        yield j, end
        t = end


def diffusion_coefficients(robot: RobotParams, temperature_k: float) -> tuple[float, float]:
    """``(D_t [m^2/s], D_r [rad^2/s])`` of the centre of reaction and the heading.

    ``D_t = kT / (6 pi eta (R1 + R2))``, ``D_r = kT (R1 + R2) / (6 pi eta L^2 R1 R2)``
    (physics.md section 7, derived in docs/noise.md section 2).
    """
    kT = BOLTZMANN_J_K * temperature_k
    r1, r2 = robot.radius1_m, robot.radius2_m
    drag = 6 * math.pi * robot.viscosity_pa_s
    L = robot.rest_length_m
    return kT / (drag * (r1 + r2)), kT * (r1 + r2) / (drag * L * L * r1 * r2)


@dataclass(frozen=True)
class NoiseDiagnostics:
    """How much the thermal noise matters for a robot moving at ``speed_m_s``.

    Attributes
    ----------
    translational_diffusion_m2_s, rotational_diffusion_rad2_s : float
        ``D_t``, ``D_r``.
    peclet_number : float
        ``speed L / D_t`` (drift over diffusion across one body length; inf without noise).
    drift_dominates_after_s : float
        ``4 D_t / speed^2``: after this time the drift ``speed t`` exceeds the diffusive spread
        ``sqrt(4 D_t t)`` (inf when the robot does not move, 0 without noise).
    """

    translational_diffusion_m2_s: float
    rotational_diffusion_rad2_s: float
    peclet_number: float
    drift_dominates_after_s: float


def noise_diagnostics(robot: RobotParams, temperature_k: float, speed_m_s: float
                      ) -> NoiseDiagnostics:
    """:class:`NoiseDiagnostics` of ``robot`` at ``temperature_k`` moving at ``speed_m_s``."""
    dt, dr = diffusion_coefficients(robot, temperature_k)
    v = abs(float(speed_m_s))
    pe = math.inf if dt == 0 else v * robot.rest_length_m / dt
    after = (0.0 if dt == 0 else math.inf) if v == 0 else 4 * dt / (v * v)
    return NoiseDiagnostics(dt, dr, pe, after)


def averaged_amplitudes(robot: RobotParams, settings: NoiseSettings) -> np.ndarray:
    """Dimensionless rates per unit normal ``(x, y, phi)`` of the averaged model's thermal term
    (``sqrt(2 D / h)`` in units of ``L omega`` and ``omega``)."""
    dt, dr = diffusion_coefficients(robot, settings.temperature_k)
    h = settings.step_s
    v = math.sqrt(2 * dt / h) / robot.velocity_scale_m_s
    return np.array([v, v, math.sqrt(2 * dr / h) / robot.omega_rad_s])


def sphere_force_amplitudes(robot: RobotParams, settings: NoiseSettings) -> np.ndarray:
    """Dimensionless thermal force per unit normal on spheres 1 and 2, ``(f1, f1, f2, f2)``
    (``sqrt(2 kT 6 pi eta R_i / h)`` in units of ``6 pi eta R L omega``)."""
    kT = BOLTZMANN_J_K * settings.temperature_k
    drag = 6 * math.pi * robot.viscosity_pa_s
    h, F = settings.step_s, robot.force_scale_n
    f1 = math.sqrt(2 * kT * drag * robot.radius1_m / h) / F
    f2 = math.sqrt(2 * kT * drag * robot.radius2_m / h) / F
    return np.array([f1, f1, f2, f2])


#: The full model's thermal term must be held over at most this fraction of a forcing period
#: and of the spring's relaxation time (both of which it resolves).
FULL_MODEL_CELL_FRACTION = 0.1


def noise_step_problem(robot: RobotParams, model: str, settings: NoiseSettings) -> str:
    """Why the noise grid is too coarse for ``model`` (``''`` if it is not). The averaged
    models move on the scale of many forcing periods and their noise is additive: any cell up
    to a forcing period is fine there. The full model resolves every period and the spring's
    relaxation (rate ``K`` in units of ``omega``), so its cells must be small against both."""
    if model != 'full' or not settings.thermal:
        return ''
    times = {'forcing period': 2 * math.pi / robot.omega_rad_s}
    if robot.robot_type == 'spring':
        K = robot.dimensionless().K
        if K > 0:
            times['spring relaxation time'] = 1.0 / (K * robot.omega_rad_s)
    name, shortest = min(times.items(), key=lambda kv: kv[1])
    if settings.step_s <= FULL_MODEL_CELL_FRACTION * shortest:
        return ''
    return (f'noise_step_s = {settings.step_s:g} s is too coarse for the full model: its '
            f'{name} is {shortest:.3g} s (use at most {FULL_MODEL_CELL_FRACTION * shortest:.2g} s)')
