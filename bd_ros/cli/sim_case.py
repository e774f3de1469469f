"""What the modules of ``bd-sim`` share: its name, its usage error, the flags of an SI run,
the :class:`Case` a run simulates and the checks of a run from a file (:func:`check_file_run`).

:mod:`bd_ros.cli.sim` (the command), :mod:`bd_ros.cli.sim_text` (its text output) and
:mod:`bd_ros.cli.sim_view` (the live view) import these from here, so that none of them
imports another to get them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from bd_ros.cli.common import reject_flags

__all__ = ['PROG', 'UsageError', 'SI_FLAGS', 'SI_UNITS', 'DIMLESS_UNITS', 'Case',
           'check_file_run']

#: The command's name, as its output and errors start.
PROG = 'bd-sim'


class UsageError(ValueError):
    """Bad command-line input (reported in one line, exit status 2)."""


#: Flags of an SI run of one robot: the dynamics_node parameter each overrides.
SI_FLAGS = {'model': 'model', 'robot': 'robot_type', 'a': 'forcing_a_m_s2',
            'b': 'forcing_b_m_s2', 'stiffness': 'stiffness_n_m',
            'rod_amplitude': 'rod_amplitude_m', 'x': 'initial_x_m', 'y': 'initial_y_m',
            'heading': 'initial_heading_rad', 'temperature': 'temperature_k',
            'seed': 'noise_seed'}

SI_UNITS = {'length': 'm', 'time': 's', 'angle': 'rad', 'velocity': 'm/s',
            'rotation_rate': 'rad/s', 'acceleration': 'm/s^2', 'stiffness': 'N/m'}
DIMLESS_UNITS = {'length': 'L', 'time': '1/omega', 'angle': 'rad', 'velocity': 'L*omega',
                 'rotation_rate': 'omega', 'acceleration': 'dimensionless',
                 'stiffness': '6*pi*eta*R*omega (k*)'}


@dataclass
class Case:
    """One robot, forcing and initial state, in the core's dimensionless terms, plus scales."""

    mode: str                       # 'si' or 'dimensionless'
    model: str
    p: Any                          # core.params.Dimensionless
    forcing: Any                    # core.forcing.Forcing
    state0: tuple[float, float, float]  # x, y (units of L), heading
    tau_end: float                  # dimensionless end time
    elliptic: tuple[float, float] | None
    robot: Any = None               # core.params.RobotParams (SI mode)
    config: str | None = None
    notes: list[str] = field(default_factory=list)   # warnings beyond the model's validity
    noise: Any = None               # core.noise.NoiseSettings (SI mode)
    length_scale: float = 1.0       # m per L (1 in dimensionless mode)
    omega: float = 1.0              # rad/s (1 in dimensionless mode)

    @property
    def velocity_scale(self) -> float:
        return self.length_scale * self.omega

    @property
    def units(self) -> dict[str, str]:
        return dict(SI_UNITS if self.mode == 'si' else DIMLESS_UNITS)

    @property
    def end_time(self) -> float:
        return self.tau_end / self.omega

    @property
    def periods(self) -> float:
        return self.tau_end / (2 * math.pi)


def check_file_run(args, run: str, config_holds: str, excluded: Sequence[str], why: str,
                   units: str = 'SI units') -> None:
    """``ValueError`` (one line) unless the flags suit a run from a file (``run``: its flag,
    ``--goals``): ``--config`` given (``config_holds``: what it must hold), none of the flags
    ``excluded`` (``why``: the reason), no ``--dimensionless`` or ``--compare`` (the run is in
    ``units``)."""
    if not args.config:
        raise ValueError(f'{run} needs --config ({config_holds})')
    reject_flags(args, excluded, f'{{flag}} cannot be combined with {run} ({why})')
    if args.dimensionless or args.compare:
        raise ValueError(f'{run} runs in {units}: no --dimensionless or --compare')
