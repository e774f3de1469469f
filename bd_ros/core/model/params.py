"""Robot parameters: SI description, the paper's dimensionless groups, and validation.

The mapping is physics.md section 1 (the paper's eq. small-par): length scale ``L`` (rest
length), time scale ``1/omega``, force scale ``F = 6 pi eta R L omega`` with ``R = (R1+R2)/2``.
Accelerations are measured in units of ``G_SCALE = 1 m/s^2`` so that the dimensionless forcing
amplitude ``a*`` is ``a`` in m/s^2 and the buoyancy group is ``m = M * G_SCALE / F``.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

__all__ = ['G_SCALE', 'VALIDITY_LIMIT', 'ModelValidityWarning', 'RobotParams', 'Dimensionless',
           'finite_number']

#: Acceleration unit of the dimensionless forcing (m/s^2): ``a* = a / G_SCALE``.
G_SCALE = 1.0
#: A small parameter (eps, delta, m*|g|) above this is "not small": the averaged model's
#: O(eps^2, delta) truncation is no longer trustworthy (physics.md sec. 5 shows ~7% heading error
#: at eps = 0.05 already).
VALIDITY_LIMIT = 0.2


class ModelValidityWarning(UserWarning):
    """Parameters outside the asymptotic range in which the averaged model holds."""


def finite_number(name: str, value: Any) -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless it is a finite real number
    (a bool is not a number here). The one finite-number check of the core."""
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value)):
        raise ValueError(f'{name} must be a finite number, got {value!r}')
    return float(value)


def _positive(name: str, value: float) -> float:
    value = finite_number(name, value)
    if value <= 0.0:
        raise ValueError(f'{name} must be positive, got {value!r}')
    return value


def _non_negative(name: str, value: float) -> float:
    value = finite_number(name, value)
    if value < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value!r}')
    return value


def _robot_type(value: str) -> str:
    if value not in ('spring', 'rod'):
        raise ValueError(f"robot_type must be 'spring' or 'rod', got {value!r}")
    return value


@dataclass(frozen=True)
class Dimensionless:
    """The paper's dimensionless robot (physics.md section 1).

    Parameters
    ----------
    robot_type : {'spring', 'rod'}
    R1, R2 : float
        Sphere radii in units of the mean radius, ``R1 + R2 = 2``.
    delta : float
        ``3R / (4L)``, sphere size over rod length, ``0 < delta < 1``.
    eps : float
        Oscillation amplitude (rod: ``l = 1 + eps*lt``). For the spring robot only the product
        ``m = eps*alpha`` enters any result.
    alpha : float
        Buoyancy group over ``eps`` (``m = eps*alpha``).
    k : float
        Spring stiffness in units of ``6 pi eta R omega`` (spring robot), ``>= 0``.
    """

    robot_type: str = 'spring'
    R1: float = 1.3
    R2: float = 0.7
    delta: float = 0.01
    eps: float = 0.05
    alpha: float = 1.0
    k: float = 0.2

    def __post_init__(self):
        _robot_type(self.robot_type)
        R1, R2 = _positive('R1', self.R1), _positive('R2', self.R2)
        if abs(R1 + R2 - 2.0) > 1e-9:
            raise ValueError(f'R1 + R2 must be 2 (radii in units of the mean radius), '
                             f'got {R1 + R2!r}')
        delta = _positive('delta', self.delta)
        if delta >= 1.0:
            raise ValueError(f'delta = 3R/(4L) must be < 1 (spheres overlap), got {delta!r}')
        _non_negative('eps', self.eps)
        finite_number('alpha', self.alpha)
        _non_negative('k', self.k)
        if self.robot_type == 'rod' and self.eps == 0.0:
            raise ValueError('eps must be positive for the rod robot (its length oscillates)')

    # Derived groups (physics.md sections 1 and 3).
    @property
    def kappa(self) -> float:
        return self.R1 * self.R2

    @property
    def Rm(self) -> float:
        return self.R1 - self.R2

    @property
    def m(self) -> float:
        """Buoyancy over viscous force, ``eps*alpha``."""
        return self.eps * self.alpha

    @property
    def gamma(self) -> float:
        return 2.0 * self.alpha / self.kappa

    @property
    def mu(self) -> float:
        return self.delta * self.alpha * self.Rm

    @property
    def K(self) -> float:
        """Spring relaxation rate ``2k/kappa`` (eq. eqn-l-A)."""
        return 2.0 * self.k / self.kappa

    def validity_problems(self, g_max: float = 1.0) -> list[str]:
        """Which small parameters are not small, each with the reason.

        ``g_max`` is the largest ``|g(t)|`` of the forcing in use (dimensionless).
        """
        out = []
        if self.delta > VALIDITY_LIMIT:
            out.append(f'delta = {self.delta:.3g} > {VALIDITY_LIMIT}: spheres too large for '
                       f'the O(delta) Oseen interaction')
        if self.robot_type == 'rod' and self.eps > VALIDITY_LIMIT:
            out.append(f'eps = {self.eps:.3g} > {VALIDITY_LIMIT}: rod oscillation too large '
                       f'for the O(eps^2) averaging')
        forcing = abs(self.m) * g_max
        if forcing > VALIDITY_LIMIT:
            out.append(f'm*|g| = {forcing:.3g} > {VALIDITY_LIMIT}: buoyancy forcing too strong '
                       f'for the O(eps^2) averaging')
        return out

    def warn_if_invalid(self, g_max: float = 1.0, stacklevel: int = 2) -> list[str]:
        problems = self.validity_problems(g_max)
        for p in problems:
            warnings.warn(f'averaged model outside its validity range: {p}',
                          ModelValidityWarning, stacklevel=stacklevel + 1)
        return problems


@dataclass(frozen=True)
class RobotParams:
    """A physical robot in SI units.

    Parameters
    ----------
    robot_type : {'spring', 'rod'}
    radius1_m, radius2_m : float
        Sphere radii R1, R2 [m]. Sphere 1 is the heavier one (excess mass ``+M``).
    rest_length_m : float
        Rest distance L between the centres [m].
    viscosity_pa_s : float
        Dynamic viscosity eta [Pa s].
    omega_rad_s : float
        Angular frequency of the fluid oscillation [rad/s].
    excess_mass_kg : float
        Excess mass M of sphere 1 over the displaced fluid [kg]; sphere 2 has ``-M``.
    stiffness_n_m : float
        Spring stiffness [N/m] (spring robot).
    rod_amplitude_m : float
        Rod length oscillation amplitude [m] (rod robot: ``l = L + A lt(omega t)``).
    """

    robot_type: str = 'spring'
    radius1_m: float = 26e-6
    radius2_m: float = 14e-6
    rest_length_m: float = 1.5e-3
    viscosity_pa_s: float = 1.0e-3
    omega_rad_s: float = 2 * math.pi * 20
    excess_mass_kg: float = 8e-12
    stiffness_n_m: float = 9.5e-6
    rod_amplitude_m: float = 75e-6

    def __post_init__(self):
        _robot_type(self.robot_type)
        r1 = _positive('radius1_m', self.radius1_m)
        r2 = _positive('radius2_m', self.radius2_m)
        L = _positive('rest_length_m', self.rest_length_m)
        _positive('viscosity_pa_s', self.viscosity_pa_s)
        _positive('omega_rad_s', self.omega_rad_s)
        finite_number('excess_mass_kg', self.excess_mass_kg)
        _non_negative('stiffness_n_m', self.stiffness_n_m)
        _non_negative('rod_amplitude_m', self.rod_amplitude_m)
        if r1 + r2 >= L:
            raise ValueError(f'rest_length_m must exceed radius1_m + radius2_m (spheres '
                             f'overlap): {L!r} <= {r1 + r2!r}')
        if self.robot_type == 'rod' and self.rod_amplitude_m <= 0.0:
            raise ValueError('rod_amplitude_m must be positive for the rod robot')
        if self.robot_type == 'rod' and self.rod_amplitude_m >= L - r1 - r2:
            raise ValueError('rod_amplitude_m must be smaller than the gap between the spheres')

    # Scales (physics.md section 1).
    @property
    def mean_radius_m(self) -> float:
        return 0.5 * (self.radius1_m + self.radius2_m)

    @property
    def force_scale_n(self) -> float:
        """``F = 6 pi eta R L omega`` [N]."""
        return (6 * math.pi * self.viscosity_pa_s * self.mean_radius_m * self.rest_length_m
                * self.omega_rad_s)

    @property
    def velocity_scale_m_s(self) -> float:
        """A dimensionless velocity ``V`` is ``V * L * omega`` m/s."""
        return self.rest_length_m * self.omega_rad_s

    @property
    def time_scale_s(self) -> float:
        return 1.0 / self.omega_rad_s

    @property
    def stiffness_scale_n_m(self) -> float:
        """``k* = stiffness / (6 pi eta R omega)``."""
        return 6 * math.pi * self.viscosity_pa_s * self.mean_radius_m * self.omega_rad_s

    def k_star(self, stiffness_n_m: float | None = None) -> float:
        s = self.stiffness_n_m if stiffness_n_m is None else stiffness_n_m
        return _non_negative('stiffness_n_m', s) / self.stiffness_scale_n_m

    def stiffness_from_k_star(self, k_star: float) -> float:
        return k_star * self.stiffness_scale_n_m

    def dimensionless(self, stiffness_n_m: float | None = None,
                      rod_amplitude_m: float | None = None) -> Dimensionless:
        """The paper's groups; ``stiffness_n_m`` / ``rod_amplitude_m`` override the stored ones.

        Rod: ``eps = rod_amplitude / L``, ``alpha = m / eps``. Spring: only ``m = eps*alpha``
        enters, and the split is ``eps = m``, ``alpha = 1``.
        """
        R = self.mean_radius_m
        m = self.excess_mass_kg * G_SCALE / self.force_scale_n
        if self.robot_type == 'rod':
            A = self.rod_amplitude_m if rod_amplitude_m is None else rod_amplitude_m
            A = _positive('rod_amplitude_m', A)
            eps = A / self.rest_length_m
            alpha = m / eps
        else:
            eps, alpha = m, 1.0
        return Dimensionless(
            robot_type=self.robot_type,
            R1=self.radius1_m / R, R2=2.0 - self.radius1_m / R,
            delta=3.0 * R / (4.0 * self.rest_length_m),
            eps=eps, alpha=alpha, k=self.k_star(stiffness_n_m),
        )
